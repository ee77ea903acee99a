"""Operations as jobs on the manager thread, each followed by persisting and storing what it changed (DESIGN §1, §6).

The formation manager and the fleet registry belong to one thread
(:class:`server.formation.worker.ManagerWorker`). :class:`ManagerJobs` is how the services reach
them: :meth:`~ManagerJobs.run` submits a function to that thread and awaits it from the event
loop; after the function (whether it returned or raised) the missions it changed are written to
the store (:class:`~server.formation.persist.MissionPersister`) and the events it emitted are
stored and fanned out (:class:`~server.services.events.EventLog`) — on the store writer's thread
(:mod:`server.services.store_writer`), which the answer waits for, so that a read made after the
answer sees them. The manager thread's tick calls :meth:`~ManagerJobs.settle` for the same after
its own changes and goes on without waiting for the store. Exceptions come back as service errors
(:func:`server.services.errors.translated`).

Operations that command the fleet go through :meth:`~ManagerJobs.operate` instead: the operation
(:data:`server.formation.ops.Op`) is handed to :attr:`ManagerJobs.ops` (an
:class:`~server.formation.ops.OpRunner`) on the manager thread, which sends its command batches
elsewhere and resumes it there with their answers, settling after every step; the caller awaits
its final result while the manager thread goes on ticking. Operations of one mission (``key``)
run one after the other, in the order asked.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import threading
from collections.abc import Awaitable, Callable
from concurrent.futures import Future
from typing import Any, TypeVar

from protocol import GcsEvent
from server.formation.manager import FormationManager
from server.formation.ops import Op, OpRunner
from server.formation.persist import MissionPersister, MissionSnapshot
from server.services.errors import translated
from server.services.events import EventLog
from server.services.store_writer import StoreWriter

__all__ = ["ManagerJobs", "Submit"]

log = logging.getLogger("skyring.server.jobs")

T = TypeVar("T")

Submit = Callable[[Callable[[], Any]], Future[Any]]
"""Runs a function on the manager thread (``ManagerWorker.submit``)."""


class ManagerJobs:
    """Jobs on the manager thread for the services (module docstring)."""

    def __init__(
        self, submit: Submit, *, manager: FormationManager, persister: MissionPersister, events: EventLog
    ) -> None:
        self._submit = submit
        self.manager = manager
        self.persister = persister
        self.events = events
        self.writer = StoreWriter()
        """Performs the store writes :meth:`settle` hands over, in order (:mod:`server.services.store_writer`)."""
        self._lock = threading.Lock()
        self._pending_snaps: dict[str, MissionSnapshot] = {}
        self._pending_events: list[GcsEvent] = []
        self._queued: Future[object] | None = None
        """The write of what is pending, submitted and not started (None: none)."""
        self.ops = OpRunner(manager.sender, submit, after_step=self._settle_step)
        """Runs the operations that command the fleet (:meth:`operate`; the fleet watch's re-plans)."""

    async def run(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on the manager thread after the jobs before it, then :meth:`settle`; its result,
        once what it changed is in the store."""

        def job() -> T:
            try:
                return fn()
            finally:
                self.settle()

        future: Future[T] = self._submit(job)
        try:
            return await _as_service_error(asyncio.wrap_future(future))
        finally:
            await self.written()

    async def operate(self, key: str | None, make: Callable[[], Op[T]]) -> T:
        """Hand the operation ``make()`` (made on the manager thread) to :attr:`ops` under ``key`` (a
        mission id; None: no order) and await its result, once what it changed is in the store;
        exceptions as service errors."""
        handed: Future[Future[T]] = self._submit(lambda: self.ops.run(key, make()))
        done = await _as_service_error(asyncio.wrap_future(handed))
        try:
            return await _as_service_error(asyncio.wrap_future(done))
        finally:
            await self.written()

    async def stored(self, write: Future[T]) -> T:
        """The result of a write handed to :attr:`writer`, once done; its exception as a service error."""
        return await _as_service_error(asyncio.wrap_future(write))

    async def written(self) -> None:
        """Wait until every store write handed over so far is done (a read after it sees them)."""
        await asyncio.wrap_future(self.writer.barrier())

    def close(self, timeout_s: float = 10.0) -> bool:
        """Perform the store writes handed over, then stop the writer; False if still writing after ``timeout_s``."""
        return self.writer.close(timeout_s)

    def settle(self) -> Future[object] | None:
        """Hand the store writer the missions changed since the last call, then the events queued (manager
        thread; they are written on the writer's thread, in that order: the tick never waits for the
        store); the write's future (None: nothing to write). What several settles hand over while the
        writer is busy is written together, the newest snapshot of each mission.

        A mission whose operation is between two steps (:meth:`OpRunner.midway
        <server.formation.ops.OpRunner.midway>`: a start waiting for its ``start`` acks) is written
        when the operation ends, as it was when an operation held the manager thread: each write of a
        large formation competes with the telemetry writes for the store. Failures are logged, not
        raised: both are handed over again at the next call (the tick's)."""
        snaps: list[MissionSnapshot] = []
        try:
            held = self.ops.midway()
            snaps = self.persister.changed(m for m in self.manager.missions() if m.id not in held)
        except Exception:
            log.exception("persisting missions failed (retried at the next tick)")
        events = self.events.take()
        if not snaps and not events:
            return None
        with self._lock:  # merged into the write queued and not started yet, if there is one
            for snap in snaps:
                self._pending_snaps[snap.id] = snap  # a newer snapshot of the same mission replaces it
            self._pending_events.extend(events)
            if self._queued is not None:
                return self._queued
            done: Future[object] = Future()
            self._queued = done
        # submitted outside the lock: a closed writer runs the write here and now, and it takes the lock
        self.writer.submit(functools.partial(self._write_pending, done))
        return done

    def _write_pending(self, done: Future[object]) -> None:
        """What the settles handed over since the last write, in one pass (the store writer's thread),
        then ``done``: however slow the store, the writer's queue holds one such write, never one per tick."""
        with self._lock:
            snaps, events = list(self._pending_snaps.values()), self._pending_events
            self._pending_snaps, self._pending_events, self._queued = {}, [], None
        try:
            if snaps:
                self.persister.write(snaps)
            if events:
                self.events.store_taken(events)
        except BaseException as e:
            done.set_exception(e)
            raise
        done.set_result(None)

    def _settle_step(self) -> None:
        self.settle()


async def _as_service_error(awaitable: Awaitable[T]) -> T:
    """``await awaitable``, its exception turned into a service error (:func:`translated`)."""
    try:
        return await awaitable
    except Exception as e:
        service_error = translated(e)
        if service_error is e:
            raise
        raise service_error from e
