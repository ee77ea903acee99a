"""The manager's store writes on a thread of their own, in order (issue 16 target 2: the manager's tick
never waits for the store).

What the manager thread changes — the missions it runs (:class:`~server.formation.persist.MissionPersister`)
and the events it emits (:class:`~server.services.events.EventLog`) — was written to the store on that
thread, at the end of every job and tick. The store is shared with the storage worker's telemetry
writer (on SQLite, one writer at a time: a 10 000-row telemetry commit holds it), so a tick waited
for the store's lock: ticks of 0.3–1.5 s with 2000 UAVs, nearly all of it waiting
(docs/capacity.md "Control plane"). Now the manager thread only takes a snapshot of what changed and
hands the write to :class:`StoreWriter`, one thread that performs the writes in the order they were
handed over. An API call that changed something awaits :meth:`StoreWriter.barrier` before it
answers, so a read made after the answer sees its writes, as before.

A write that fails is the writer's callable's business (the persister marks the mission to be
written again at the next settle, the event log keeps the events queued): the writer logs what
escapes and goes on.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future

__all__ = ["StoreWriter"]

log = logging.getLogger("skyring.server.store_writer")

_Item = tuple[Callable[[], object], "Future[object]"]


class StoreWriter:
    """One thread running store writes in the order they are submitted (module docstring); thread-safe.

    After :meth:`close`, :meth:`submit` runs the write at once on the caller's thread (a station
    that is stopping still writes what its last settles hand over)."""

    def __init__(self, *, name: str = "skyring-store-writer") -> None:
        self._queue: queue.SimpleQueue[_Item | None] = queue.SimpleQueue()
        self._closed = False
        self._lock = threading.Lock()
        self.writes = 0
        """Writes performed."""
        self.errors = 0
        """Writes that raised (logged)."""
        self.max_write_s = 0.0
        """The longest write (wall s)."""
        self._pending = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def pending(self) -> int:
        """Writes submitted and not finished."""
        return self._pending

    def submit(self, fn: Callable[[], object]) -> Future[object]:
        """Run ``fn`` after every write submitted before it; its future (its result or exception)."""
        fut: Future[object] = Future()
        with self._lock:
            if not self._closed:
                self._pending += 1
                self._queue.put((fn, fut))
                return fut
        self._perform(fn, fut)
        return fut

    def barrier(self) -> Future[object]:
        """A future done once every write submitted before it is done (never an exception)."""
        return self.submit(lambda: None)

    def close(self, timeout_s: float = 10.0) -> bool:
        """Perform the writes queued, then stop the thread; False if still writing after ``timeout_s``."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._queue.put(None)
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            self._perform(*item)
            with self._lock:
                self._pending -= 1

    def _perform(self, fn: Callable[[], object], fut: Future[object]) -> None:
        if not fut.set_running_or_notify_cancel():
            return
        t0 = time.perf_counter()
        try:
            result = fn()
        except BaseException as e:  # the submitter's future carries it; the thread goes on
            self.errors += 1
            log.warning("store write failed: %s: %s", type(e).__name__, e)
            fut.set_exception(e)
        else:
            fut.set_result(result)
        finally:
            self.writes += 1
            self.max_write_s = max(self.max_write_s, time.perf_counter() - t0)
