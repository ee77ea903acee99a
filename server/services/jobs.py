"""Operations as jobs on the manager thread, each followed by persisting and storing what it changed (DESIGN §1, §6).

The formation manager and the fleet registry belong to one thread
(:class:`server.formation.worker.ManagerWorker`). :class:`ManagerJobs` is how the services reach
them: :meth:`~ManagerJobs.run` submits a function to that thread and awaits it from the event
loop; after the function (whether it returned or raised) the missions it changed are written to
the store (:class:`~server.formation.persist.MissionPersister`) and the events it emitted are
stored and fanned out (:class:`~server.services.events.EventLog`), so that a read made after
the answer sees them. The manager thread's tick calls :meth:`~ManagerJobs.settle` for the same
after its own changes. Exceptions come back as service errors (:func:`server.services.errors.translated`).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

from server.formation.manager import FormationManager
from server.formation.persist import MissionPersister
from server.services.errors import translated
from server.services.events import EventLog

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

    async def run(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on the manager thread after the jobs before it, then :meth:`settle`; its result."""

        def job() -> T:
            try:
                return fn()
            finally:
                self.settle()

        try:
            future: Future[T] = self._submit(job)
            return await asyncio.wrap_future(future)
        except Exception as e:
            service_error = translated(e)
            if service_error is e:
                raise
            raise service_error from e

    def settle(self) -> None:
        """Persist the missions changed since the last call, then store the events queued (manager thread).

        Failures are logged, not raised: both are retried at the next call (the tick's)."""
        try:
            self.persister.sync(self.manager.missions())
        except Exception:
            log.exception("persisting missions failed (retried at the next tick)")
        self.events.flush()
