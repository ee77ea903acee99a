"""The missions service: create, read, start, abort, complete, join, delete, release preview (DESIGN §1, §5, §6, §7).

:class:`MissionService` is what the API's mission routes call. Reads come from the store (the
missions are persisted before an operation answers); operations run on the manager thread
(:meth:`ManagerJobs.operate <server.services.jobs.ManagerJobs.operate>`: the thread does not wait
for the fleet's answers, the operations of one mission run in the order asked, each step is
persisted and its events stored and fanned out), each after a check that the mission is stored,
so an unknown mission is refused before anything is queued. Outcomes are typed: :class:`MissionView`
(the stored mission with each UAV's link), :class:`Operation` (the mission after it, a result per
UAV commanded, the events), and
the refusals of :mod:`server.services.errors` (``StartFailed`` when no UAV started, ``JoinFailed``
when the UAV did not join, ``InvalidState``, ``JoinRefused``, ``MissionNotFound`` ...).

Use::

    missions = MissionService(engine, jobs, links=fleet.links)
    view = await missions.create(spec)
    op = await missions.start(view.record.id, time_scale=10.0)   # StartFailed if none started
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine

from protocol import GcsEvent, validate_id
from protocol.mission import MissionSpec
from server.fleet.commands import UavResult
from server.fleet.registry import LinkState
from server.formation.manager import OperationResult
from server.formation.ops import Op, no_commands
from server.services.errors import JoinFailed, MissionNotFound, StartFailed
from server.services.jobs import ManagerJobs
from server.services.release_preview import release_preview
from server.store import MissionRecord, MissionState, MissionUavRecord, repo

__all__ = ["MissionService", "MissionView", "Operation", "checked_mission_id", "mission_exists"]


@dataclass(frozen=True)
class MissionView:
    """A stored mission: its row, its formation (slot order as stored) and each UAV's link (absent: not heard)."""

    record: MissionRecord
    uavs: list[MissionUavRecord]
    links: Mapping[str, LinkState]


@dataclass(frozen=True)
class Operation:
    """What an operation did: the mission after it, how every UAV commanded answered (its re-plans'
    commands included), and the events it emitted, in order."""

    mission: MissionView
    results: dict[str, UavResult]
    events: list[GcsEvent]


def checked_mission_id(mission_id: str) -> str:
    """``mission_id`` if it follows the id rule (docs/wire.md §1), else :class:`MissionNotFound` naming the rule."""
    try:
        return validate_id(mission_id, what="mission id")
    except ValueError as e:
        raise MissionNotFound(mission_id, reason=str(e)) from None


def mission_exists(engine: Engine, mission_id: str) -> bool:
    """Whether the store holds ``mission_id`` (False when it cannot say: the hub refuses the subscription)."""
    try:
        with engine.connect() as conn:
            return repo.get_mission(conn, mission_id) is not None
    except Exception:
        return False


class MissionService:
    """Missions for the API (module docstring).

    ``engine``: the store. ``jobs``: the manager thread. ``links``: the fleet's link per UAV now
    (:meth:`server.services.fleet.FleetService.links`). ``clock_ns``: wall time of a start (UNIX ns).
    """

    def __init__(
        self,
        engine: Engine,
        jobs: ManagerJobs,
        *,
        links: Callable[[], Mapping[str, LinkState]],
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.engine = engine
        self.jobs = jobs
        self._links = links
        self._clock_ns = clock_ns

    # -- reads ------------------------------------------------------------------------------
    def exists(self, mission_id: str) -> bool:
        """Whether the store holds ``mission_id``."""
        return mission_exists(self.engine, mission_id)

    def get(self, mission_id: str) -> MissionView:
        """The stored mission, or :class:`MissionNotFound`."""
        checked_mission_id(mission_id)
        with self.engine.connect() as conn:
            rec = repo.get_mission(conn, mission_id)
            if rec is None:
                raise MissionNotFound(mission_id)
            uavs = repo.list_mission_uavs(conn, mission_id)
        return MissionView(rec, uavs, self._links())

    def page(self, *, state: MissionState | None = None, limit: int = 100, offset: int = 0) -> list[MissionView]:
        """A page of stored missions, oldest first (only ``state`` when given)."""
        links = self._links()
        with self.engine.connect() as conn:
            records = repo.list_missions(conn, state=state, limit=limit, offset=offset)
            return [MissionView(r, repo.list_mission_uavs(conn, r.id), links) for r in records]

    # -- operations -------------------------------------------------------------------------
    async def create(self, spec: MissionSpec, *, target_id: str = "target-1") -> MissionView:
        """A new draft mission for ``spec``, stored before it is managed (a store that refuses it leaves nothing)."""
        manager, persister = self.jobs.manager, self.jobs.persister

        def job() -> tuple[str, Future[object]]:
            m = manager.create(spec, target_id=target_id)
            # written by the store writer, after what was handed to it before; taken as written already,
            # so that no settle hands over the mission while it is being created
            return m.id, self.jobs.writer.submit(functools.partial(persister.create_snapshot, persister.hand_over(m)))

        mission_id, stored = await self.jobs.run(job)
        try:
            await self.jobs.stored(stored)
        except BaseException:
            await self.jobs.run(lambda: manager.forget(mission_id))
            raise
        return self.get(mission_id)

    async def start(self, mission_id: str, *, time_scale: float = 1.0, lead_s: float = 1.0) -> Operation:
        """Assign and start every UAV; t0 = now + ``lead_s``. :class:`StartFailed` (with the per-UAV
        results) when no UAV acked its assignment or its start: the mission stays unstarted."""
        manager = self.jobs.manager
        result = await self._operate(
            mission_id, lambda: manager.start_op(mission_id, self._clock_ns(), time_scale=time_scale, lead_s=lead_s)
        )
        if result.refusal is not None:
            raise StartFailed(mission_id, result.refusal.reason, result.refusal.results)
        return self._operation(result)

    async def abort(self, mission_id: str, *, reason: str) -> Operation:
        """Abort a mission that is not finished: every UAV of its formation is told to abort."""
        manager = self.jobs.manager
        return self._operation(await self._operate(mission_id, lambda: manager.abort_op(mission_id, reason=reason)))

    async def complete(self, mission_id: str) -> Operation:
        """Complete a running mission: every UAV of its formation is released."""
        manager = self.jobs.manager
        return self._operation(await self._operate(mission_id, lambda: manager.complete_op(mission_id)))

    async def join(self, mission_id: str, uav_id: str) -> Operation:
        """Add ``uav_id`` to a draft or running mission, placed by its current bearing.
        ``JoinRefused`` before any command; :class:`JoinFailed` when it did not take its assignment or start."""
        manager = self.jobs.manager
        result = await self._operate(mission_id, lambda: manager.join_op(mission_id, uav_id))
        if result.refusal is not None:
            raise JoinFailed(mission_id, uav_id, result.refusal.reason, result.refusal.results)
        return self._operation(result)

    async def release_preview(self, mission_id: str, uav_ids: Sequence[str]) -> dict[str, Any]:
        """What-if: the formation of running ``mission_id`` without ``uav_ids``, JSON-ready
        (:mod:`server.services.release_preview`); nothing is changed or sent."""
        self.get(mission_id)  # MissionNotFound before queueing anything
        return await release_preview(self.jobs, mission_id, uav_ids)

    async def delete(self, mission_id: str) -> None:
        """Delete a mission that is not running or assigned (``InvalidState`` otherwise); its
        telemetry and events stay."""
        self.get(mission_id)
        manager, persister = self.jobs.manager, self.jobs.persister

        def job() -> Future[object]:
            # stored but not managed (not loadable at recovery): the row goes all the same
            with contextlib.suppress(MissionNotFound):
                manager.forget(mission_id)  # MissionStateError while running or assigned
            return self.jobs.writer.submit(lambda: persister.delete(mission_id))  # after its writes handed over

        deleted = await self.jobs.operate(mission_id, lambda: no_commands(job))  # after its operations in flight
        await self.jobs.stored(deleted)

    async def _operate(self, mission_id: str, op: Callable[[], Op[OperationResult]]) -> OperationResult:
        self.get(mission_id)  # MissionNotFound before queueing anything
        return await self.jobs.operate(mission_id, op)

    def _operation(self, result: OperationResult) -> Operation:
        assert result.mission is not None
        results = dict(result.results)
        r = result.replan
        while r is not None:
            results.update(r.results)
            r = r.replan
        return Operation(self.get(result.mission.id), results, result.all_events())
