"""The telemetry writer: one thread that stores received UAV states in batches (DESIGN §6).

Producers call :meth:`TelemetryWriter.offer` with a decoded :class:`protocol.UavState`, the wall time
it arrived and its mission. ``offer`` never blocks: it queues the sample on a bounded queue (a
:class:`collections.deque` under the writer's lock), or counts it as dropped and returns False when
the queue is full. The writer thread takes up to ``batch_size`` samples (default 10000), waiting at
most ``max_delay_s`` (default 0.2 s) after a batch's first one, and inserts the batch with one
executemany of plain tuples (:func:`server.store.repo.insert_telemetry_values`) in ONE transaction
(sizes and costs measured: docs/capacity.md).

A batch that fails is logged and counted in ``write_errors``, then:

- when the store is unreachable (:func:`server.store.db.is_unavailable`: a refused or lost
  connection, a server shutting down or starting up — a database restart), it is retried
  with capped exponential backoff and jitter (``retry_backoff_s`` doubling to
  ``retry_backoff_max_s``, :class:`server.store.outage.Backoff`) until the store is back,
  however long that takes. Meanwhile ``offer`` keeps queueing up to the bound and counts what
  exceeds it in ``dropped_queue_full``: nothing accepted is dropped. Once a batch goes
  through, the backlog follows in full batches (the catch-up). Each attempt is idempotent
  (:mod:`server.store.outage`: a probe row counted in the same transaction), so a batch whose
  COMMIT was cut off is neither stored twice nor lost. PostgreSQL's pooled connections left
  stale by the restart are replaced at checkout (``pool_pre_ping``, :mod:`server.store.db`).
- for any other failure (a lock held longer than the lock timeout, a constraint, ...) it is
  retried once after ``retry_backoff_s``; if that fails too, its rows are counted as dropped
  (``dropped_write_failed``) and the writer carries on with the next batch.

Counters (:meth:`TelemetryWriter.stats`, all since start):

- ``received``: calls to ``offer``; ``accepted``: of those, queued;
- ``written``: rows committed; ``batches``: transactions committed;
- ``dropped`` = ``dropped_queue_full`` + ``dropped_write_failed`` + ``dropped_closed``
  (offered after ``close``);
- ``write_errors``: failed attempts (a batch that succeeds on retry counts 1);
- ``last_batch_rows``, ``last_batch_s`` (duration of the last committed transaction, s),
  ``max_lag_s`` (largest ``now - received`` of a batch's oldest sample when it was
  committed, s: how far storage runs behind reception), ``queue_depth``, ``queue_maxsize``,
  ``max_queue_depth`` (the most samples queued at once);
- outages: ``outages`` (times the store became unreachable), ``store_unavailable`` (1 during
  one), ``outage_s`` (length of the current or last one: first failed attempt to first commit,
  s), ``catch_up_s`` (from that commit until every sample accepted by then was stored, s; 0
  before any outage), ``commits_recovered`` (batches found already committed on retry); their
  ``/metrics`` names and help are :data:`server.store.outage.OUTAGE_COUNTERS` and ``OUTAGE_GAUGES``.

A writer closed during an outage keeps retrying what it holds: ``close(timeout)`` returns
False until the store is back and the queue is written.

``flush(timeout)`` waits until everything accepted before the call is stored (or dropped);
``close(timeout)`` stops accepting, drains the queue and stops the thread. Use it as a context
manager so the thread never outlives its owner.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any, Final, TypeAlias

from sqlalchemy import Connection, Engine

from protocol.messages import UavState
from server.store.db import is_unavailable, writes
from server.store.outage import DEFAULT_RETRY_BACKOFF_MAX_S, DEFAULT_RETRY_BACKOFF_S, Backoff, count_like, probe_of
from server.store.telemetry import insert_telemetry_values, telemetry_values

__all__ = ["DEFAULT_BATCH_SIZE", "DEFAULT_MAX_DELAY_S", "DEFAULT_QUEUE_SIZE", "TelemetryWriter"]

log = logging.getLogger(__name__)

DEFAULT_BATCH_SIZE: Final = 10_000
"""Large enough that at fleet rates ``max_delay_s`` ends a batch: every transaction rewrites the
index leaf page of each UAV it touches (batch sizes measured: docs/capacity.md)."""
DEFAULT_MAX_DELAY_S: Final = 0.2
DEFAULT_QUEUE_SIZE: Final = 100_000
"""About 2 s of a 5000-UAV fleet at 10 Hz."""
_IDLE_POLL_S: Final = 1.0
"""Longest sleep of an idle writer (offer, flush and close wake it at once)."""

_Item: TypeAlias = tuple[UavState, int, str | None]


class TelemetryWriter:
    """Batched, single-threaded telemetry storage through ``engine`` (see the module docstring).

    The thread starts in the constructor. ``maxsize`` bounds the queue (samples),
    ``batch_size`` the rows per transaction, ``max_delay_s`` how long a partial batch waits
    for more samples (s), ``retry_backoff_s`` the pause before retrying a failed batch (s; the
    first of the backoff while the store is unreachable), ``retry_backoff_max_s`` the longest
    pause of that backoff (s; default :data:`~server.store.outage.DEFAULT_RETRY_BACKOFF_MAX_S`, or
    ``retry_backoff_s`` when that is longer), ``rng`` its jitter (default: an unseeded :class:`random.Random`).
    """

    def __init__(
        self,
        engine: Engine,
        *,
        maxsize: int = DEFAULT_QUEUE_SIZE,
        batch_size: int = DEFAULT_BATCH_SIZE,
        max_delay_s: float = DEFAULT_MAX_DELAY_S,
        retry_backoff_s: float = DEFAULT_RETRY_BACKOFF_S,
        retry_backoff_max_s: float | None = None,
        rng: random.Random | None = None,
        name: str = "skyring-telemetry-writer",
    ) -> None:
        if retry_backoff_max_s is None:  # the default cap, or the first pause if that is longer
            retry_backoff_max_s = max(DEFAULT_RETRY_BACKOFF_MAX_S, retry_backoff_s)
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1 (the queue is bounded), got {maxsize}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not max_delay_s > 0:
            raise ValueError(f"max_delay_s must be > 0, got {max_delay_s}")
        if not retry_backoff_s >= 0:
            raise ValueError(f"retry_backoff_s must be >= 0, got {retry_backoff_s}")
        if not retry_backoff_max_s >= retry_backoff_s:
            raise ValueError(
                f"retry_backoff_max_s must be >= retry_backoff_s ({retry_backoff_s}), got {retry_backoff_max_s}"
            )
        self._engine = engine
        self._write_engine = writes(engine)
        self._batch_size = batch_size
        self._max_delay_s = max_delay_s
        self._retry_backoff_s = retry_backoff_s
        self._retry_backoff_max_s = retry_backoff_max_s
        self._rng = rng if rng is not None else random.Random()
        self._maxsize = maxsize
        # The queue is a deque guarded by _lock: offer() and the writer each take the lock
        # once per sample / once per batch, and the writer is woken only when it waits
        # (first sample after idling, a full batch, a flush or a close).
        self._items: deque[_Item] = deque()
        self._lock = threading.Lock()
        self._work = threading.Condition(self._lock)  # the writer waits on it
        self._done_cv = threading.Condition(self._lock)  # flush() waits on it
        self._space = threading.Condition(self._lock)  # a blocking offer() waits on it
        self._closing = False
        self._writer_idle = False  # waiting for a first sample
        self._writer_filling = False  # waiting for a partial batch to fill
        self._flushers = 0  # flush() calls waiting: the writer must not hold back a partial batch
        self._received = 0
        self._accepted = 0
        self._written = 0
        self._batches = 0
        self._dropped_queue_full = 0
        self._dropped_write_failed = 0
        self._dropped_closed = 0
        self._write_errors = 0
        self._last_batch_rows = 0
        self._last_batch_s = 0.0
        self._max_lag_s = 0.0
        self._max_queue_depth = 0
        self._outages = 0
        self._outage_began_mono: float | None = None  # set while the store is unreachable
        self._outage_s = 0.0
        self._catch_up_s = 0.0
        self._catch_up_from: tuple[float, int] | None = None  # (monotonic s, done-count to reach)
        self._commits_recovered = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    # --- producer side ------------------------------------------------------------------

    def offer(
        self,
        state: UavState,
        *,
        mission_id: str | None,
        received_ns: int | None = None,
        block_s: float = 0.0,
    ) -> bool:
        """Queue one decoded state for storage.

        ``mission_id``: the mission the sample is stored under (None: no mission);
        ``received_ns``: UNIX ns when it arrived (default now). ``block_s``: how long to wait
        for room when the queue is full (0, the default: never block; a producer that drains
        Zenoh must not wait: it would stall every BLOCK publisher behind its router). Returns
        False, and counts the sample as dropped, when there is no room or the writer is closed.
        """
        item: _Item = (state, time.time_ns() if received_ns is None else received_ns, mission_id)
        return self._offer_items([item], block_s) == 1

    def offer_many(self, states: Sequence[UavState], *, received_ns: int | None = None, block_s: float = 0.0) -> int:
        """Queue decoded states, each under its own ``mission_id``, all received at ``received_ns``
        (default now): :meth:`offer` for a batch, one lock for all. ``block_s`` bounds each wait for
        room; what finds none is dropped (counted). Returns how many were queued."""
        rx = time.time_ns() if received_ns is None else received_ns
        return self._offer_items([(state, rx, state.mission_id) for state in states], block_s)

    def _offer_items(self, batch: list[_Item], block_s: float) -> int:
        items = self._items
        n = len(batch)
        i = 0
        with self._lock:
            self._received += n
            while i < n:
                if self._closing:
                    self._dropped_closed += n - i
                    break
                room = self._maxsize - len(items)
                if room <= 0 and block_s > 0:
                    self._work.notify()
                    self._space.wait_for(lambda: len(items) < self._maxsize or self._closing, block_s)
                    if self._closing:
                        continue
                    room = self._maxsize - len(items)
                if room <= 0:
                    self._dropped_queue_full += n - i
                    break
                take = min(room, n - i)
                items.extend(batch if take == n else batch[i : i + take])
                if len(items) > self._max_queue_depth:
                    self._max_queue_depth = len(items)
                i += take
                self._accepted += take
                if self._writer_idle or (self._writer_filling and len(items) >= self._batch_size):
                    self._work.notify()
        return i

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until every sample accepted before this call is written or dropped.

        Returns False if that did not happen within ``timeout`` seconds."""
        with self._lock:
            target = self._accepted
            self._flushers += 1
            self._work.notify()
            try:
                return self._done_cv.wait_for(lambda: self._done() >= target, timeout)
            finally:
                self._flushers -= 1

    def close(self, timeout: float | None = None) -> bool:
        """Stop accepting samples, write what is queued, stop the thread.

        Returns False if the thread was still draining after ``timeout`` seconds (call
        again to keep waiting). Idempotent."""
        with self._lock:
            self._closing = True
            self._work.notify()
            self._space.notify_all()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def __enter__(self) -> TelemetryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, int | float]:
        """A consistent snapshot of the counters (see the module docstring)."""
        with self._lock:
            return {
                "received": self._received,
                "accepted": self._accepted,
                "written": self._written,
                "batches": self._batches,
                "dropped": self._dropped_queue_full + self._dropped_write_failed + self._dropped_closed,
                "dropped_queue_full": self._dropped_queue_full,
                "dropped_write_failed": self._dropped_write_failed,
                "dropped_closed": self._dropped_closed,
                "write_errors": self._write_errors,
                "last_batch_rows": self._last_batch_rows,
                "last_batch_s": self._last_batch_s,
                "max_lag_s": self._max_lag_s,
                "queue_depth": len(self._items),
                "queue_maxsize": self._maxsize,
                "max_queue_depth": self._max_queue_depth,
                "outages": self._outages,
                "store_unavailable": int(self._outage_began_mono is not None),
                "outage_s": self._outage_s
                if self._outage_began_mono is None
                else time.monotonic() - self._outage_began_mono,
                "catch_up_s": self._catch_up_s,
                "commits_recovered": self._commits_recovered,
            }

    @property
    def alive(self) -> bool:
        """Whether the writer thread is running."""
        return self._thread.is_alive()

    # --- extension point ----------------------------------------------------------------

    def write_rows(self, conn: Connection, rows: Sequence[tuple[Any, ...]]) -> None:
        """Insert one batch inside the open transaction ``conn`` (the driver's executemany of
        :func:`~server.store.repo.telemetry_values` tuples, :func:`~server.store.repo.insert_telemetry_values`).

        Subclasses may override it to observe or delay writes (the tests simulate a slow
        database this way); they must call ``super().write_rows(conn, rows)`` to store."""
        insert_telemetry_values(conn, rows)

    def count_rows(self, conn: Connection, key: tuple[Any, ...]) -> int:
        """Stored rows matching a batch's probe ``key``, inside the open transaction ``conn``
        (:func:`server.store.outage.count_like`: what makes a retry idempotent)."""
        return count_like(conn, key)

    # --- writer thread ------------------------------------------------------------------

    def _done(self) -> int:
        return self._written + self._dropped_write_failed

    def _run(self) -> None:
        while batch := self._gather():
            self._write(batch)

    def _gather(self) -> list[_Item]:
        """Up to batch_size samples: wait for the first, then at most max_delay_s for the
        batch to fill, but not at all while a flush() or close() is waiting. Returns an
        empty list only when closing with nothing left."""
        with self._lock:
            while not self._items:
                if self._closing:
                    return []
                self._writer_idle = True
                self._work.wait(_IDLE_POLL_S)
                self._writer_idle = False
            deadline = time.monotonic() + self._max_delay_s
            while len(self._items) < self._batch_size and not (self._closing or self._flushers):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._writer_filling = True
                self._work.wait(remaining)
                self._writer_filling = False
            take = min(len(self._items), self._batch_size)
            batch = [self._items.popleft() for _ in range(take)]
            self._space.notify_all()
            return batch

    def _drop_failed(self, n_rows: int) -> None:
        with self._done_cv:
            self._dropped_write_failed += n_rows
            self._done_cv.notify_all()

    def _write(self, batch: list[_Item]) -> None:
        try:
            rows = [telemetry_values(state, received_ns=rx, mission_id=mission) for state, rx, mission in batch]
            oldest_rx_ns = min(rx for _, rx, _ in batch)
            key = probe_of(rows)
        except Exception:  # something that is not a UavState was offered: no retry can help
            log.exception("telemetry batch of %d samples could not be turned into rows, dropped", len(batch))
            with self._lock:
                self._write_errors += 1
            self._drop_failed(len(batch))
            return
        backoff = Backoff(self._retry_backoff_s, self._retry_backoff_max_s, self._rng)
        stored_before: list[int] = []  # the probe count seen by the last attempt that got that far
        other_failures = 0
        while True:
            t0 = time.perf_counter()
            try:
                inserted = self._attempt(rows, key, stored_before)
            except Exception as e:  # the writer must survive any failure of one batch
                with self._lock:
                    self._write_errors += 1
                if is_unavailable(e):
                    pause_s = backoff.next_s()
                    self._outage_attempt_failed(len(rows), pause_s, e)
                    time.sleep(pause_s)
                    continue
                other_failures += 1
                if other_failures == 1:
                    log.warning("telemetry batch of %d rows failed, retrying once", len(rows), exc_info=True)
                    time.sleep(self._retry_backoff_s)
                    continue
                log.error("telemetry batch of %d rows failed twice, dropped", len(rows), exc_info=True)
                self._drop_failed(len(rows))
                return
            self._committed(len(rows), time.perf_counter() - t0, oldest_rx_ns, recovered=not inserted)
            return

    def _attempt(self, rows: list[tuple[Any, ...]], key: tuple[Any, ...], before: list[int]) -> bool:
        """One transaction for a batch. False if an earlier attempt's cut-off COMMIT had in fact
        stored it (the probe count grew since that attempt), True if this one inserted it.
        ``before`` carries the probe count from one attempt to the next."""
        with self._write_engine.begin() as conn:
            n = self.count_rows(conn, key)
            if before and n > before[0]:
                return False
            before[:] = [n]
            self.write_rows(conn, rows)
        return True

    def _outage_attempt_failed(self, n_rows: int, pause_s: float, exc: BaseException) -> None:
        with self._lock:
            first = self._outage_began_mono is None
            if first:
                self._outage_began_mono = time.monotonic()
                self._outages += 1
                self._catch_up_from = None
            queued = len(self._items)
        if first:
            log.warning(
                "store unreachable (%s): retrying a telemetry batch of %d rows with backoff up to %.1f s; "
                "%d/%d samples queued",
                exc,
                n_rows,
                self._retry_backoff_max_s,
                queued,
                self._maxsize,
            )
        else:
            log.debug("store still unreachable (%s), next attempt in %.2f s", exc, pause_s)

    def _committed(self, n_rows: int, elapsed_s: float, oldest_rx_ns: int, *, recovered: bool) -> None:
        lag_s = (time.time_ns() - oldest_rx_ns) * 1e-9
        now = time.monotonic()
        back_after_s: float | None = None
        with self._done_cv:
            self._written += n_rows
            self._batches += 1
            self._commits_recovered += int(recovered)
            self._last_batch_rows = n_rows
            self._last_batch_s = elapsed_s
            self._max_lag_s = max(self._max_lag_s, lag_s)
            if self._outage_began_mono is not None:  # the store is back: catch up with what is queued
                back_after_s = self._outage_s = now - self._outage_began_mono
                self._outage_began_mono = None
                self._catch_up_from = (now, self._accepted)
            if self._catch_up_from is not None and self._done() >= self._catch_up_from[1]:
                self._catch_up_s = now - self._catch_up_from[0]
                self._catch_up_from = None
            queued = len(self._items)
            self._done_cv.notify_all()
        if back_after_s is not None:
            log.warning("store back after %.1f s; catching up with %d queued samples", back_after_s, queued)
