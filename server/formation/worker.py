"""One thread that owns the formation manager: jobs in order, a periodic tick between them.

The formation manager and the fleet registry are single-threaded by design
(:mod:`server.formation.manager`). :class:`ManagerWorker` is their owner: API handlers submit jobs
(:meth:`submit` returns a :class:`concurrent.futures.Future`; ``await asyncio.wrap_future(f)``
from the event loop), and between jobs the worker runs ``tick()`` every ``period_s`` wall
seconds (the fleet watch: drain the inbox, link states, re-plans, live metrics). A job or a
tick that raises is logged and reported through its future; the worker keeps going. Jobs
that take long (commands to a silent UAV) delay the next tick, never overlap it.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

__all__ = ["ManagerWorker", "WorkerStopped"]

log = logging.getLogger("skyring.server.worker")

T = TypeVar("T")

RECENT_TICKS = 600
"""Ticks whose durations :attr:`ManagerWorker.recent_ticks_s` keeps (about a minute at 10 Hz)."""


class WorkerStopped(RuntimeError):
    """The worker is stopped: the job was not run."""


class ManagerWorker:
    """Runs jobs and a periodic ``tick`` on one thread (module docstring)."""

    def __init__(self, tick: Callable[[], None], *, period_s: float = 0.1, name: str = "skyring-manager") -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self._tick = tick
        self._period_s = period_s
        self._jobs: queue.SimpleQueue[tuple[Callable[[], Any], Future[Any]] | None] = queue.SimpleQueue()
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.ticks = 0
        self.tick_errors = 0
        self.last_tick_s = 0.0
        self.max_tick_s = 0.0
        self.recent_ticks_s: deque[float] = deque(maxlen=RECENT_TICKS)
        """The durations (s) of the last :data:`RECENT_TICKS` ticks, oldest first (``/metrics`` quantiles)."""

    def start(self) -> None:
        self._thread.start()

    def submit(self, fn: Callable[[], T]) -> Future[T]:
        """Run ``fn`` on the worker thread after the jobs before it."""
        fut: Future[T] = Future()
        if self._stopping.is_set():
            fut.set_exception(WorkerStopped("the ground station is shutting down"))
            return fut
        self._jobs.put((fn, fut))
        return fut

    def stop(self, timeout_s: float = 10.0) -> bool:
        """Finish the current job, fail the queued ones, stop; False if still busy after ``timeout_s``."""
        self._stopping.set()
        self._jobs.put(None)
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        while True:
            try:
                item = self._jobs.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                item[1].set_exception(WorkerStopped("the ground station is shutting down"))
        return not self._thread.is_alive()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._stopping.is_set():
            timeout = max(0.0, next_tick - time.monotonic())
            try:
                item = self._jobs.get(timeout=timeout)
            except queue.Empty:
                item = None
                if self._stopping.is_set():
                    break
                self._run_tick()
                next_tick = time.monotonic() + self._period_s
                continue
            if item is None:
                break
            fn, fut = item
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as e:  # reported to the caller through its future
                fut.set_exception(e)
            if time.monotonic() >= next_tick:
                self._run_tick()
                next_tick = time.monotonic() + self._period_s

    def _run_tick(self) -> None:
        t0 = time.perf_counter()
        try:
            self._tick()
        except Exception:
            self.tick_errors += 1
            log.exception("ground-station tick failed")
        dt = time.perf_counter() - t0
        self.ticks += 1
        self.last_tick_s = dt
        self.max_tick_s = max(self.max_tick_s, dt)
        self.recent_ticks_s.append(dt)

    def tick_quantiles(self, qs: tuple[float, ...] = (0.5, 0.99, 1.0)) -> dict[float, float]:
        """Quantiles (nearest rank) of the recent tick durations (s); empty before the first tick."""
        ticks = sorted(self.recent_ticks_s)
        if not ticks:
            return {}
        return {q: ticks[min(len(ticks), max(1, math.ceil(q * len(ticks)))) - 1] for q in qs}
