"""The fleet service: the UAVs the ground station knows and commands to them, a result per UAV (DESIGN §4, §5).

:class:`FleetService` keeps a read-only snapshot of the fleet registry (:meth:`~FleetService.refresh`,
called by the manager thread's tick; one plain dict per UAV) so that the API reads the fleet
without touching the registry, and merges it with the UAVs the store remembers from before a
restart. Commands (``hold``, ``resume``, ``return``, ``release``) go out as one operation
(:meth:`ManagerJobs.operate <server.services.jobs.ManagerJobs.operate>`: the manager thread does not
wait for the answers), to many UAVs in parallel, each with its own result
(:class:`~server.fleet.commands.UavResult`): one silent UAV cannot fail the others. A UAV that
acked ``return`` or ``release`` leaves the formation of every running mission it flew (the
manager re-plans the others, after the operations of that mission in flight), before the answer.

Use::

    results = await fleet.command("hold", ["uav-1", "uav-2"], actor="ops")   # {uav_id: UavResult}
    result = await fleet.command_one("uav-1", "hold", actor="ops")  # CommandRefused / CommandNoReply
"""

from __future__ import annotations

import asyncio
import time
import uuid
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

from sqlalchemy import Engine

from protocol import Command, CommandOp, validate_id
from server.fleet.commands import UavResult
from server.fleet.registry import FleetRegistry, LinkState
from server.formation.ops import Batch, Op
from server.ingest.states import state_sample
from server.services.errors import CommandNoReply, CommandRefused, UavNotFound
from server.services.jobs import ManagerJobs
from server.store import UavRecord, repo

__all__ = ["LEAVES_FORMATION", "FleetService", "checked_uav_id"]

LEAVES_FORMATION: tuple[CommandOp, ...] = ("return", "release")
"""Commands after which a UAV that acked no longer flies its missions."""


def checked_uav_id(uav_id: str) -> str:
    """``uav_id`` if it follows the id rule (docs/wire.md §1), else :class:`UavNotFound` naming the rule."""
    try:
        return validate_id(uav_id, what="uav id")
    except ValueError as e:
        raise UavNotFound(f"no uav {uav_id!r}: {e}") from None


def _from_store(rec: UavRecord) -> dict[str, Any]:
    """A UAV the store remembers but that has not been heard since the ground station started."""
    return {
        "uav_id": rec.id,
        "link": None,
        "reason": "not heard since the ground station started",
        "first_seen_ns": rec.first_seen_ns,
        "last_seen_ns": rec.last_seen_ns,
        "token": None,
        "samples": 0,
        "mode": rec.last_mode,
        "mission_id": rec.mission_id,
        "slot": None,
        "degraded": None,
        "missions": [],
        "last_state": None,
    }


def _served(item: dict[str, Any]) -> dict[str, Any]:
    """A snapshot entry with its last state as JSON-ready data."""
    st = item.get("last_state")
    return {**item, "last_state": state_sample(st)} if st is not None and not isinstance(st, dict) else item


class FleetService:
    """The fleet for the API (module docstring). ``clock_ns``: wall time of a command (UNIX ns)."""

    def __init__(
        self,
        registry: FleetRegistry,
        engine: Engine,
        jobs: ManagerJobs,
        *,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.registry = registry
        self.engine = engine
        self.jobs = jobs
        self._clock_ns = clock_ns
        self.snapshot: tuple[dict[str, Any], ...] = ()
        """One dict per UAV of the registry, by id (``last_state`` a UavState), as of the last :meth:`refresh`."""

    # -- the snapshot (manager thread) ------------------------------------------------------
    def refresh(self) -> None:
        """Take a new snapshot of the registry (call on the manager thread)."""
        flying = self.jobs.manager.running_by_uav()  # one pass over the missions, not one per UAV
        out = []
        for rec in self.registry.records():
            st = rec.last_state
            out.append(
                {
                    "uav_id": rec.uav_id,
                    "link": rec.link,
                    "reason": rec.reason,
                    "first_seen_ns": rec.first_seen_ns,
                    "last_seen_ns": rec.last_seen_ns,
                    "token": rec.token,
                    "samples": rec.samples,
                    "mode": st.mode if st is not None else None,
                    "mission_id": st.mission_id if st is not None else None,
                    "slot": st.slot if st is not None else None,
                    "degraded": st.degraded if st is not None else None,
                    "last_state": st,  # immutable; turned into JSON when served
                    "missions": [m.id for m in flying.get(rec.uav_id, ())],
                }
            )
        self.snapshot = tuple(out)

    # -- reads (any thread) -----------------------------------------------------------------
    def links(self) -> dict[str, LinkState]:
        """The link state of every UAV heard since the ground station started."""
        return {u["uav_id"]: u["link"] for u in self.snapshot}

    def heard(self, uav_id: str) -> dict[str, Any] | None:
        """The snapshot entry of a UAV heard since the ground station started, or None."""
        for item in self.snapshot:
            if item["uav_id"] == uav_id:
                return item
        return None

    def all(self) -> list[dict[str, Any]]:
        """Every UAV heard now or remembered by the store, by id, JSON-ready."""
        out = {u["uav_id"]: _served(u) for u in self.snapshot}
        with self.engine.connect() as conn:
            stored = repo.list_uavs(conn)
        for rec in stored:
            out.setdefault(rec.id, _from_store(rec))
        return [out[k] for k in sorted(out)]

    def get(self, uav_id: str) -> dict[str, Any]:
        """One UAV, JSON-ready; :class:`UavNotFound` if it was never heard."""
        checked_uav_id(uav_id)
        live = self.heard(uav_id)
        if live is not None:
            return _served(live)
        with self.engine.connect() as conn:
            rec = repo.get_uav(conn, uav_id)
        if rec is None:
            raise UavNotFound(f"no uav {uav_id!r}: never heard")
        return _from_store(rec)

    # -- commands ---------------------------------------------------------------------------
    async def command(self, op: CommandOp, uav_ids: Sequence[str], *, actor: str) -> dict[str, UavResult]:
        """Send ``op`` to every UAV of ``uav_ids`` in parallel; a result per UAV, in the given order.

        Every id must be heard since the ground station started (:class:`UavNotFound` before
        anything is sent). Each UAV's command carries the mission it flies (its first running
        one) and that mission's time. A UAV that acked ``return`` or ``release`` is taken out
        of every running mission it flew, ``actor`` named in the reason."""
        ids = list(dict.fromkeys(checked_uav_id(u) for u in uav_ids))
        unknown = [u for u in ids if self.heard(u) is None]
        if unknown:
            raise UavNotFound(f"no uav {unknown[0]!r}: not heard since the ground station started")
        manager = self.jobs.manager

        def send() -> Op[tuple[dict[str, UavResult], dict[str, list[str]]]]:
            now = self._clock_ns()
            flown = {u: [m.id for m in manager.missions_of(u)] for u in ids}
            commands = {}
            for u in ids:
                m = manager.get(flown[u][0]) if flown[u] else None
                commands[u] = Command(
                    op=op,
                    command_id=f"api.{op}.{uuid.uuid4().hex[:16]}",
                    stamp_ns=now,
                    t_s=m.mission_time_s(now) if m is not None else 0.0,
                    mission_id=m.id if m is not None else None,
                )
            results = yield Batch(commands)
            return results, flown

        def leave(mission_id: str, uav_id: str) -> Op[None]:
            m = next((m for m in manager.missions_of(uav_id) if m.id == mission_id), None)
            if m is not None:  # not taken out (or deleted) meanwhile
                yield from manager.remove_op(mission_id, uav_id, f"{op} commanded by {actor}")

        results, flown = await self.jobs.operate(None, send)  # per-UAV order: the sender's locks
        if op in LEAVES_FORMATION:
            leaving = [(mid, u) for u, result in results.items() if result.ok for mid in flown[u]]
            await asyncio.gather(*(self.jobs.operate(mid, partial(leave, mid, u)) for mid, u in leaving))
        return results

    async def command_one(self, uav_id: str, op: CommandOp, *, actor: str) -> UavResult:
        """:meth:`command` to one UAV: its result when it acked, else
        :class:`CommandRefused` or :class:`CommandNoReply`."""
        result = (await self.command(op, [uav_id], actor=actor))[uav_id]
        if result.outcome == "refused":
            raise CommandRefused(result)
        if result.outcome == "no_reply":
            raise CommandNoReply(result)
        return result
