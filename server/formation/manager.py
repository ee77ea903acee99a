"""The formation manager: missions, assignments and re-plans (DESIGN §1, §3, §4, §5, §7; CONTROL_SPEC §9).

:class:`FormationManager` owns the missions (:class:`~server.formation.mission.Mission`) and talks to the
fleet only through a :class:`~server.bus.base.Bus`; it reads link states and last states from a
:class:`~server.fleet.registry.FleetRegistry`. It never sits in the control loop: it tells each UAV its
slot, the UAVs it listens to (the information graph's edges), theta_d, the ring gap
representatives and the mission clock, and the agents fly on local information.

Operations and their semantics:

* :meth:`~FormationManager.start_op` — slot order and theta_d from
  :func:`protocol.mission.slot_ids`; ring gaps from each UAV's *current* bearing as
  last reported (its position seen from the spec's target), else its initial bearing; the
  clock ``t0 = now + lead``. Every UAV gets an ``assign`` (retried with the same
  ``command_id``, :mod:`server.fleet.commands`), then every UAV that acked gets ``start``. The
  mission runs if at least one UAV acked ``start``; those are the active UAVs. UAVs that did
  not start are taken out at once with a re-plan of the others (so nobody waits for a
  neighbour that will never fly), each reported with its reason.
* :meth:`~FormationManager.loss_ops` — a lost UAV leaves the formation it flies: survivors keep
  their relative slot order (:func:`sim_core.formation.without`), the chain is re-linked, the
  ring closes over the gap, theta_d = 2 pi / (n - 1), ring gaps from the survivors' current
  bearings. Survivors whose slot, neighbours or spacing changed get a new ``assign`` (same
  mission and clock: agents keep tracking, docs/agents.md). The spec sent lists exactly the
  remaining UAVs, in slot order (:meth:`FormationManager.spec_for`). Losing the last UAV
  aborts the mission.
* :meth:`~FormationManager.join_op` — :mod:`server.formation.joining`.
* :meth:`~FormationManager.abort_op` / :meth:`~FormationManager.complete_op` — ``abort`` or
  ``release`` to every UAV of the formation; the state changes whatever the UAVs answer
  (an operator's decision), and each answer is reported.
* :meth:`~FormationManager.take_over` — after a ground-station restart: missions from a store
  are taken over; for each running one, UAVs whose last state says ``tracking`` (or ``hold``)
  this mission in their planned slot are left alone, reachable UAVs that are not flying it
  are assigned and started again, lost ones are re-planned away, and UAVs not heard yet are
  registered as expected so that the registry declares them lost if they stay silent.

Ring assignments that give a UAV a neighbour it did not have are followed, once the UAV reports
that it hears its neighbours, by the same assignment again with gap representatives from the
current bearings (:meth:`~FormationManager.poll`, :mod:`server.formation.regap`).

Re-plans, recovery reconciliation and gap refreshes are the manager's
:class:`~server.formation.replan.Replanner`, given the manager's command builders.

Every operation is an :data:`~server.formation.ops.Op` (``*_op``): a generator that yields its
command batches and is resumed with the fleet's answers, so that its owner never waits on the
fleet (:class:`~server.formation.ops.OpRunner`; the plain methods ``start``, ``join``, ``abort``,
... run it inline, blocking, for tests and scripts). It returns an :class:`OperationResult`
(:mod:`server.formation.outcomes`: per-UAV :class:`~server.fleet.commands.UavResult`, the events,
and a ``refusal`` when a start or a join sent its commands and did not happen) and publishes its
events (``mission.started``, ``mission.replanned``, ``uav.lost``, ...) through the bus as the
answers arrive; the last ``max_events`` are kept in :attr:`FormationManager.events`. Not
thread-safe: one owner thread calls it and runs the operations' steps.
"""

from __future__ import annotations

import math
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Literal, TypeVar

from protocol import Command, CommandOp, GcsEvent, validate_id
from protocol.clock import check_time_scale
from protocol.keys import new_mission_id
from protocol.messages import assign_command
from protocol.mission import MissionSpec, initial_bearings, slot_ids
from server.bus.base import Bus
from server.clock import Clock
from server.fleet.commands import CommandPolicy, CommandSender, UavResult
from server.fleet.registry import FleetRegistry
from server.formation.joining import join
from server.formation.mission import Mission, MissionNotFound, plan_detail
from server.formation.ops import Batch, Op, run_inline
from server.formation.outcomes import JoinError, OperationResult, Refusal, plain, results_detail, why
from server.formation.regap import GapRefreshWatch
from server.formation.replan import Replanner, current_bearing_rad, spec_for
from sim_core.formation import SlotPlan, plan_formation, without

__all__ = ["FormationManager", "JoinError", "OperationResult"]

_LIVE = ("draft", "assigned", "running")
"""Mission states in which a formation may hold a UAV (a start in flight included)."""

T = TypeVar("T")


class FormationManager:
    """Missions and their formations (module docstring).

    ``bus``: the I/O seam. ``registry``: link and last states of the fleet (read; recovery
    registers expected UAVs in it). ``clock``: wall time for stamps (default: the registry's).
    ``policy``: command timeout, attempts and retry delay; ``sleep`` waits between attempts.
    ``gap_refresh_timeout_s``: how long (wall) :meth:`poll` waits for a ring UAV with a new
    neighbour to hear it before giving up its gap refresh (:mod:`server.formation.regap`); None turns
    the refresh off.
    """

    def __init__(
        self,
        bus: Bus,
        registry: FleetRegistry,
        *,
        clock: Clock | None = None,
        policy: CommandPolicy | None = None,
        sleep: Callable[[float], None] = time.sleep,
        max_events: int = 10_000,
        gap_refresh_timeout_s: float | None = 5.0,
        on_event: Callable[[GcsEvent], None] | None = None,
    ) -> None:
        self.bus = bus
        self.registry = registry
        self.clock: Clock = clock if clock is not None else registry.clock
        self.sender = CommandSender(bus, policy, sleep=sleep)
        self._missions: dict[str, Mission] = {}
        self.events: deque[GcsEvent] = deque(maxlen=max_events)
        self.gap_refresh = GapRefreshWatch(timeout_s=gap_refresh_timeout_s) if gap_refresh_timeout_s else None
        self.replanner = Replanner(
            registry,
            self.clock,
            self.sender,
            assign=self.assign_command,
            op=self.op_command,
            emit=self.emit,
            watch=self.gap_refresh,
        )
        """Re-plans, recovery reconciliation and ring gap refreshes (:mod:`server.formation.replan`)."""
        self.on_event = on_event
        """Called with every event emitted, after it is published (the ground station stores them)."""

    # -- missions ---------------------------------------------------------------------------
    def create(self, spec: MissionSpec, mission_id: str | None = None, *, target_id: str = "target-1") -> Mission:
        """A new draft mission for ``spec`` (id: given, validated and unused, else generated)."""
        if mission_id is None:
            mission_id = new_mission_id()
        validate_id(mission_id, what="mission id")
        validate_id(target_id, what="target id")
        if mission_id in self._missions:
            raise ValueError(f"mission {mission_id!r} already exists")
        now = self.clock.wall_ns()
        m = Mission(id=mission_id, spec=spec, target_id=target_id, created_ns=now, updated_ns=now)
        self._missions[mission_id] = m
        return m

    def get(self, mission_id: str) -> Mission:
        """The mission, or :class:`~server.formation.mission.MissionNotFound`."""
        m = self._missions.get(mission_id)
        if m is None:
            raise MissionNotFound(mission_id)
        return m

    def missions(self) -> list[Mission]:
        """Every mission, in creation order."""
        return list(self._missions.values())

    def forget(self, mission_id: str) -> Mission:
        """Stop managing a mission that is not running or assigned (it is being deleted)."""
        m = self.get(mission_id)
        m.require("delete", "draft", "completed", "aborted")
        del self._missions[mission_id]
        return m

    def missions_of(self, uav_id: str) -> list[Mission]:
        """Running missions whose formation holds ``uav_id``."""
        return [m for m in self._missions.values() if m.state == "running" and uav_id in m.slot_ids]

    def running_by_uav(self) -> dict[str, list[Mission]]:
        """:meth:`missions_of` for every UAV at once (one pass over the missions; UAVs in none are absent)."""
        out: dict[str, list[Mission]] = {}
        for m in self._missions.values():
            if m.state == "running":
                for uav_id in m.slot_ids:
                    out.setdefault(uav_id, []).append(m)
        return out

    # -- start ------------------------------------------------------------------------------
    def start_op(
        self, mission_id: str, now_ns: int, time_scale: float = 1.0, lead_s: float = 1.0
    ) -> Op[OperationResult]:
        """Assign and start every UAV of a draft (or assigned) mission; t0 = now_ns + lead_s (module docstring)."""
        m = self.get(mission_id)
        m.require("start", "draft", "assigned")
        check_time_scale(time_scale)
        if not (math.isfinite(lead_s) and lead_s >= 0.0):
            raise ValueError(f"lead_s must be finite and >= 0, got {lead_s}")
        spec = m.spec
        order = slot_ids(spec)
        initial = dict(zip((u.id for u in spec.uavs), initial_bearings(spec), strict=True))
        bearings = [_or(self.current_bearing_rad(u, m, target_t_s=0.0), initial[u]) for u in order]
        m.t0_ns, m.time_scale = now_ns + round(lead_s * 1e9), time_scale
        m.slot_ids, m.plans = order, plan_formation(spec.architecture, order, bearings)
        m.version += 1
        m.active, m.removed = set(), {}
        m.updated_ns = now_ns
        results = yield Batch({p.uav_id: self.assign_command(m, p, now_ns) for p in m.plans})
        assigned = [u for u in order if results[u].ok]
        if not assigned:
            return self._start_failed(m, "no UAV acked its assignment", results)
        m.state = "assigned"
        results.update((yield Batch({u: self.op_command(m, "start", now_ns) for u in assigned})))
        started = [u for u in assigned if results[u].op == "start" and results[u].ok]
        if not started:
            return self._start_failed(m, "no UAV acked start", results)
        m.state, m.active = "running", set(started)
        self.replanner.watch_new_neighbours(m, {u: results[u] for u in started}, None)
        ev = self.emit(
            "mission.started",
            m,
            {
                "t0_ns": m.t0_ns,
                "time_scale": m.time_scale,
                "version": m.version,
                "slot_ids": list(m.slot_ids),
                "plans": plan_detail(m.plans),
                "edges": [list(e) for e in m.graph().edges()],
                "active": sorted(m.active),
                **results_detail(results),
            },
        )
        out = OperationResult(m, results, [ev])
        not_started = {u: why(results[u]) for u in order if u not in m.active}
        if not_started:
            out.replan = yield from self.replanner.replan(
                m, without(order, list(not_started)), removed=not_started, reason="did not start"
            )
            # UAVs that took their assignment but not the start would wait for it forever: release them
            stuck = [u for u in assigned if u not in m.active]
            if stuck:
                out.replan.results.update((yield Batch({u: self.op_command(m, "abort", now_ns) for u in stuck})))
        return out

    def _start_failed(self, m: Mission, reason: str, results: dict[str, UavResult]) -> OperationResult:
        ev = self.emit("mission.start_failed", m, {"reason": reason, **results_detail(results)})
        return OperationResult(m, results, [ev], refusal=Refusal(reason, results))

    # -- loss -------------------------------------------------------------------------------
    def loss_ops(self, lost: Mapping[str, str]) -> tuple[list[OperationResult], dict[str, Op[OperationResult]]]:
        """UAVs lost together (``uav_id: reason``, e.g. one registry update after a host died): at once a
        ``uav.lost`` event (``mission=None``) for each UAV in no formation, and per mission whose
        formation holds any of them (running, or being started) **one** operation (:meth:`lost_op`),
        by mission id. Re-planning UAV by UAV would re-assign the survivors once per lost UAV, and
        command UAVs about to be judged lost too: a 500-UAV host killed kept the manager in re-plans
        for minutes (bench/soak.py)."""
        by_mission: dict[str, dict[str, str]] = {}
        idle: list[OperationResult] = []
        for uav_id, reason in lost.items():
            missions = [m for m in self._missions.values() if m.state in _LIVE and uav_id in m.slot_ids]
            if not missions:
                idle.append(self._lost_alone(uav_id, reason))
            for m in missions:
                by_mission.setdefault(m.id, {})[uav_id] = reason
        return idle, {mid: self.lost_op(mid, removed) for mid, removed in by_mission.items()}

    def lost_op(self, mission_id: str, lost: Mapping[str, str]) -> Op[OperationResult]:
        """``lost`` UAVs leave ``mission_id``: a ``uav.lost`` event each, and one re-plan without all
        of them. Judged when it runs (after the operations of the mission before it): UAVs that are
        no longer in its running formation (a start that did not take them, a re-plan that removed
        them) get a ``uav.lost`` of no mission, and no re-plan."""
        m = self.get(mission_id)
        flying = m.state == "running"
        removed = {u: r for u, r in lost.items() if flying and u in m.slot_ids}
        events = [self._lost_alone(u, r).events[0] for u, r in lost.items() if u not in removed]
        if not removed:
            return OperationResult(m, {}, events)
        events += [
            self.emit("uav.lost", m, {"uav_id": u, "reason": r, "slot_ids": list(m.slot_ids)})
            for u, r in removed.items()
        ]
        result = OperationResult(m, {}, events)
        names = ", ".join(list(removed)[:3]) + (f" and {len(removed) - 3} more" if len(removed) > 3 else "")
        result.replan = yield from self.replanner.replan(
            m, without(m.slot_ids, list(removed)), removed=dict(removed), reason=f"{names} lost"
        )
        return result

    def _lost_alone(self, uav_id: str, reason: str) -> OperationResult:
        return OperationResult(None, {}, [self.emit("uav.lost", None, {"uav_id": uav_id, "reason": reason})])

    def remove_op(self, mission_id: str, uav_id: str, reason: str) -> Op[OperationResult]:
        """Take ``uav_id`` out of a running mission (e.g. released by an operator) and re-plan the others."""
        m = self.get(mission_id)
        m.require("remove a UAV from", "running")
        if uav_id not in m.slot_ids:
            raise JoinError(f"{uav_id} is not in mission {m.id!r}")
        ev = self.emit("uav.removed", m, {"uav_id": uav_id, "reason": reason, "slot_ids": list(m.slot_ids)})
        out = OperationResult(m, {}, [ev])
        out.replan = yield from self.replanner.replan(
            m, without(m.slot_ids, [uav_id]), removed={uav_id: reason}, reason=reason
        )
        return out

    # -- join (server.formation.joining) ---------------------------------------------------
    def join_op(self, mission_id: str, uav_id: str) -> Op[OperationResult]:
        """Add ``uav_id`` to a draft or running mission, placed by its current bearing (module docstring;
        :func:`server.formation.joining.join`)."""
        return join(self, mission_id, uav_id)

    # -- abort / complete -------------------------------------------------------------------
    def abort_op(self, mission_id: str, *, reason: str = "operator") -> Op[OperationResult]:
        """Abort a mission that is not finished: ``abort`` to every UAV of its formation."""
        m = self.get(mission_id)
        m.require("abort", "draft", "assigned", "running")
        return (yield from self._finish(m, "aborted", "abort", reason))

    def complete_op(self, mission_id: str) -> Op[OperationResult]:
        """Complete a running mission: ``release`` to every UAV of its formation."""
        m = self.get(mission_id)
        m.require("complete", "running")
        return (yield from self._finish(m, "completed", "release", "completed"))

    def _finish(
        self, m: Mission, state: Literal["aborted", "completed"], op: CommandOp, reason: str
    ) -> Op[OperationResult]:
        now = self.clock.wall_ns()
        targets = m.slot_ids if m.state in ("assigned", "running") else []
        results = yield Batch({u: self.op_command(m, op, now) for u in targets})
        m.state = state
        m.active = set()
        m.updated_ns = now
        ev = self.emit(f"mission.{state}", m, {"reason": reason, **results_detail(results)})
        return OperationResult(m, results, [ev])

    # -- recovery ---------------------------------------------------------------------------
    def take_over(self, missions: Iterable[Mission]) -> dict[str, Op[OperationResult]]:
        """Take over missions from a store after a restart (module docstring): each is managed from
        now on, and each running one has a reconciliation to run (:meth:`reconcile_op`), by mission id.

        Call it after the registry has listened to the fleet for a moment (at least
        ``stale_after_s``): a UAV it has not heard from is not commanded but expected.
        """
        taken = list(missions)
        for m in taken:
            if m.id in self._missions:
                raise ValueError(f"mission {m.id!r} is already managed")
        for m in taken:
            self._missions[m.id] = m
        return {m.id: self.reconcile_op(m.id) for m in taken if m.state == "running"}

    def reconcile_op(self, mission_id: str) -> Op[OperationResult]:
        """Bring a running mission's UAVs back to its plan without touching those already flying it
        (:meth:`server.formation.replan.Replanner.reconcile`)."""
        m = self.get(mission_id)
        m.require("reconcile", "running")
        return (yield from self.replanner.reconcile(m))

    # -- the operations run inline (blocking: unit tests and scripts) -------------------------
    def start(self, mission_id: str, now_ns: int, time_scale: float = 1.0, lead_s: float = 1.0) -> OperationResult:
        """:meth:`start_op` with its commands sent and waited for on this thread."""
        return self.inline(self.start_op(mission_id, now_ns, time_scale, lead_s))

    def join(self, mission_id: str, uav_id: str) -> OperationResult:
        """:meth:`join_op` with its commands sent and waited for on this thread."""
        return self.inline(self.join_op(mission_id, uav_id))

    def abort(self, mission_id: str, *, reason: str = "operator") -> OperationResult:
        """:meth:`abort_op` with its commands sent and waited for on this thread."""
        return self.inline(self.abort_op(mission_id, reason=reason))

    def complete(self, mission_id: str) -> OperationResult:
        """:meth:`complete_op` with its commands sent and waited for on this thread."""
        return self.inline(self.complete_op(mission_id))

    def remove(self, mission_id: str, uav_id: str, reason: str) -> OperationResult:
        """:meth:`remove_op` with its commands sent and waited for on this thread."""
        return self.inline(self.remove_op(mission_id, uav_id, reason))

    def on_lost(self, uav_id: str, reason: str = "lost") -> list[OperationResult]:
        """:meth:`on_lost_all` of one UAV."""
        return self.on_lost_all({uav_id: reason})

    def on_lost_all(self, lost: Mapping[str, str]) -> list[OperationResult]:
        """:meth:`loss_ops` run inline: one result per mission re-planned, then one with ``mission=None``
        per lost UAV that flew none."""
        idle, ops = self.loss_ops(lost)
        return [self.inline(op) for op in ops.values()] + idle

    def recover(self, missions: Iterable[Mission]) -> list[OperationResult]:
        """:meth:`take_over` with each reconciliation run inline."""
        return [self.inline(op) for op in self.take_over(missions).values()]

    def reconcile(self, mission_id: str) -> OperationResult:
        """:meth:`reconcile_op` with its commands sent and waited for on this thread."""
        return self.inline(self.reconcile_op(mission_id))

    def inline(self, op: Op[T]) -> T:
        """Run ``op`` on this thread, each batch sent by :attr:`sender` and waited for (:func:`run_inline`)."""
        return run_inline(op, self.sender)

    # -- ring gap refresh (server.formation.regap) ------------------------------------------
    def poll(self, now_mono_s: float | None = None) -> list[OperationResult]:
        """Send the gap refreshes that are due (:mod:`server.formation.regap`) without waiting for their
        replies, and return the results of those sent earlier that are in (:meth:`Replanner.poll
        <server.formation.replan.Replanner.poll>`); call it after each registry update."""
        return self.replanner.poll(self._missions, now_mono_s)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop sending: the gap refreshes queued are sent first (at most ``timeout_s``)."""
        self.replanner.close(timeout_s)

    # -- re-planning ------------------------------------------------------------------------
    def current_bearing_rad(self, uav_id: str, m: Mission, *, target_t_s: float) -> float | None:
        """Bearing of ``uav_id`` seen from ``m``'s target (:func:`server.formation.replan.current_bearing_rad`)."""
        return current_bearing_rad(self.registry, uav_id, m, target_t_s=target_t_s)

    spec_for = staticmethod(spec_for)

    # -- commands and events ----------------------------------------------------------------
    def assign_command(self, m: Mission, plan: SlotPlan, now_ns: int) -> Command:
        """``m``'s assignment of ``plan``'s UAV (a new command id), stamped ``now_ns`` (wall ns)."""
        assert m.t0_ns is not None
        return assign_command(
            plan,
            command_id=_command_id(m, "assign"),
            stamp_ns=now_ns,
            t_s=m.mission_time_s(now_ns),
            mission_id=m.id,
            spec=m.spec,
            t0_ns=m.t0_ns,
            time_scale=m.time_scale,
            target_id=m.target_id,
        )

    def op_command(self, m: Mission, op: CommandOp, now_ns: int) -> Command:
        """A bare ``op`` command of ``m`` (a new command id), stamped ``now_ns`` (wall ns)."""
        return Command(
            op=op, command_id=_command_id(m, op), stamp_ns=now_ns, t_s=m.mission_time_s(now_ns), mission_id=m.id
        )

    def emit(self, type: str, mission: Mission | None, detail: dict[str, Any]) -> GcsEvent:
        """Record an event, publish it through the bus and return it (stamped now)."""
        now = self.clock.wall_ns()
        ev = GcsEvent(
            type=type,
            mission_id=mission.id if mission is not None else None,
            detail=plain(detail),
            stamp_ns=now,
            t_s=mission.mission_time_s(now) if mission is not None else 0.0,
        )
        self.events.append(ev)
        self.bus.publish_event(ev)
        if self.on_event is not None:
            self.on_event(ev)
        return ev


def _command_id(m: Mission, op: str) -> str:
    """Unique per command (agents replay the first reply of a known id); readable in audits."""
    return f"{m.id}.v{m.version}.{op}.{uuid.uuid4().hex[:12]}"


def _or(value: float | None, default: float) -> float:
    return default if value is None else value
