"""A thread that sends commands the formation manager need not wait for (issue 16 target 2).

The manager's loop (:class:`~server.formation.worker.ManagerWorker`) must not block on a fleet
that answers slowly: the ring gap refreshes (:mod:`server.formation.regap`) are due on any tick, and
an overloaded agent host took 12-20 s to answer them, ticks that long stalled mission starts. The
manager hands such a batch to :class:`Dispatcher` (:meth:`~Dispatcher.submit`) and collects its
results on a later tick (:meth:`concurrent.futures.Future.done`); the batches run one after
the other, in the order submitted, on one daemon thread started on first use.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

__all__ = ["Dispatcher"]

log = logging.getLogger("skyring.server.dispatch")

T = TypeVar("T")


class Dispatcher:
    """Runs submitted callables in order on one daemon thread (module docstring); thread-safe."""

    def __init__(self, name: str = "skyring-dispatch") -> None:
        self.name = name
        self._jobs: queue.SimpleQueue[tuple[Future[Any], Callable[[], Any]] | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._closed = False

    def submit(self, fn: Callable[[], T]) -> Future[T]:
        """Queue ``fn``; its future holds its result or exception. RuntimeError once closed."""
        future: Future[T] = Future()
        with self._lock:
            if self._closed:
                raise RuntimeError("the dispatcher is closed")
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
                self._thread.start()
            self._jobs.put((future, fn))
        return future

    def close(self, timeout_s: float = 5.0) -> None:
        """Refuse new jobs, let the queued ones finish (at most ``timeout_s``), stop the thread."""
        with self._lock:
            self._closed = True
            thread = self._thread
            self._jobs.put(None)
        if thread is not None:
            thread.join(timeout_s)

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            future, fn = job
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(fn())
            except BaseException as e:  # the manager collects it with the result
                log.exception("a dispatched command batch failed")
                future.set_exception(e)
