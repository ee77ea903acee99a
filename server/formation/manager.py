"""The formation manager: missions, assignments and re-plans (DESIGN §1, §3, §4, §5, §7; CONTROL_SPEC §9).

:class:`FormationManager` owns the missions (:class:`~server.formation.mission.Mission`) and talks to the
fleet only through a :class:`~server.bus.base.Bus`; it reads link states and last states from a
:class:`~server.fleet.registry.FleetRegistry`. It never sits in the control loop: it tells each UAV its
slot, the UAVs it listens to (the information graph's edges), theta_d, the ring gap
representatives and the mission clock, and the agents fly on local information.

Operations and their semantics:

* :meth:`~FormationManager.start` — slot order and theta_d from
  :func:`protocol.mission.slot_ids`; ring gaps from each UAV's *current* bearing as
  last reported (its position seen from the spec's target), else its initial bearing; the
  clock ``t0 = now + lead``. Every UAV gets an ``assign`` (retried with the same
  ``command_id``, :mod:`server.fleet.commands`), then every UAV that acked gets ``start``. The
  mission runs if at least one UAV acked ``start``; those are the active UAVs. UAVs that did
  not start are taken out at once with a re-plan of the others (so nobody waits for a
  neighbour that will never fly), each reported with its reason.
* :meth:`~FormationManager.on_lost` — a lost UAV leaves the formation it flies: survivors keep
  their relative slot order (:func:`sim_core.formation.without`), the chain is re-linked, the
  ring closes over the gap, theta_d = 2 pi / (n - 1), ring gaps from the survivors' current
  bearings. Survivors whose slot, neighbours or spacing changed get a new ``assign`` (same
  mission and clock: agents keep tracking, docs/agents.md). The spec sent lists exactly the
  remaining UAVs, in slot order (:meth:`FormationManager.spec_for`). Losing the last UAV
  aborts the mission.
* :meth:`~FormationManager.join` — the UAV is placed by its current bearing
  (:func:`sim_core.formation.insert_by_bearing`); it is assigned first (if it does not ack,
  nothing else changes), then the members whose plan changed, then it is started.
* :meth:`~FormationManager.abort` / :meth:`~FormationManager.complete` — ``abort`` or
  ``release`` to every UAV of the formation; the state changes whatever the UAVs answer
  (an operator's decision), and each answer is reported.
* :meth:`~FormationManager.recover` — after a ground-station restart: missions from a store
  are taken over; for each running one, UAVs whose last state says ``tracking`` (or ``hold``)
  this mission in their planned slot are left alone, reachable UAVs that are not flying it
  are assigned and started again, lost ones are re-planned away, and UAVs not heard yet are
  registered as expected so that the registry declares them lost if they stay silent.

Ring assignments that give a UAV a neighbour it did not have are followed, once the UAV reports
that it hears its neighbours, by the same assignment again with gap representatives from the
current bearings (:meth:`~FormationManager.poll`, :mod:`server.formation.regap`).

Re-plans, recovery reconciliation and gap refreshes are the manager's
:class:`~server.formation.replan.Replanner`, given the manager's command builders.

Every operation returns an :class:`OperationResult` (:mod:`server.formation.outcomes`: per-UAV
:class:`~server.fleet.commands.UavResult`, the events, and a ``refusal`` when a start or a join
sent its commands and did not happen) and publishes its events (``mission.started``, ``mission.replanned``,
``uav.lost``, ``uav.joined``, ``mission.aborted``, ...) through the bus; the last
``max_events`` are kept in :attr:`FormationManager.events`. Not thread-safe: one owner thread
calls it (commands to different UAVs still go out in parallel).
"""

from __future__ import annotations

import math
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Any, Literal

from protocol import Command, CommandOp, GcsEvent, validate_id
from protocol.clock import check_time_scale
from protocol.keys import new_mission_id
from protocol.messages import assign_command
from protocol.mission import MissionSpec, UavSpec, initial_bearings, slot_ids
from server.bus.base import Bus
from server.clock import Clock
from server.fleet.commands import CommandPolicy, CommandSender, UavResult
from server.fleet.registry import FleetRegistry
from server.formation.mission import Mission, MissionNotFound, plan_detail
from server.formation.outcomes import JoinError, OperationResult, Refusal, plain, reason_of, results_detail, why
from server.formation.regap import GapRefreshWatch
from server.formation.replan import Replanner, current_bearing_rad, differs, replan_detail, spec_for
from sim_core.angles import wrap_scalar
from sim_core.formation import SlotPlan, insert_by_bearing, plan_formation, without

__all__ = ["FormationManager", "JoinError", "OperationResult"]

_BUSY_MODES = ("assigned", "tracking", "hold")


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
            registry, self.clock, self.sender, assign=self._assign, op=self._op, emit=self.emit, watch=self.gap_refresh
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
    def start(self, mission_id: str, now_ns: int, time_scale: float = 1.0, lead_s: float = 1.0) -> OperationResult:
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
        results = self.sender.send_all({p.uav_id: self._assign(m, p, now_ns) for p in m.plans})
        assigned = [u for u in order if results[u].ok]
        if not assigned:
            return self._start_failed(m, "no UAV acked its assignment", results)
        m.state = "assigned"
        results.update(self.sender.send_all({u: self._op(m, "start", now_ns) for u in assigned}))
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
            out.replan = self.replanner.replan(
                m, without(order, list(not_started)), removed=not_started, reason="did not start"
            )
            # UAVs that took their assignment but not the start would wait for it forever: release them
            stuck = [u for u in assigned if u not in m.active]
            if stuck:
                out.replan.results.update(
                    {u: r for u, r in self.sender.send_all({u: self._op(m, "abort", now_ns) for u in stuck}).items()}
                )
        return out

    def _start_failed(self, m: Mission, reason: str, results: dict[str, UavResult]) -> OperationResult:
        ev = self.emit("mission.start_failed", m, {"reason": reason, **results_detail(results)})
        return OperationResult(m, results, [ev], refusal=Refusal(reason, results))

    # -- loss -------------------------------------------------------------------------------
    def on_lost(self, uav_id: str, reason: str = "lost") -> list[OperationResult]:
        """``uav_id`` is lost: a ``uav.lost`` event, and a re-plan of each running mission it flies.

        One result per mission re-planned; a single result with ``mission=None`` when it flew none.
        """
        return self.on_lost_all({uav_id: reason})

    def on_lost_all(self, lost: Mapping[str, str]) -> list[OperationResult]:
        """UAVs lost together (``uav_id: reason``, e.g. one registry update after a host died): a
        ``uav.lost`` event each, and **one** re-plan of each running mission that flies any of them,
        without all of them at once. Re-planning UAV by UAV would re-assign the survivors once per
        lost UAV, and command UAVs about to be judged lost too: a 500-UAV host killed kept the
        manager in re-plans for minutes (bench/soak.py). One result per mission re-planned, then one
        with ``mission=None`` per lost UAV that flew none."""
        by_mission: dict[str, tuple[Mission, dict[str, str]]] = {}
        idle: list[OperationResult] = []
        for uav_id, reason in lost.items():
            missions = self.missions_of(uav_id)
            if not missions:
                ev = self.emit("uav.lost", None, {"uav_id": uav_id, "reason": reason})
                idle.append(OperationResult(None, {}, [ev]))
            for m in missions:
                by_mission.setdefault(m.id, (m, {}))[1][uav_id] = reason
        out = []
        for m, removed in by_mission.values():
            events = [
                self.emit("uav.lost", m, {"uav_id": u, "reason": r, "slot_ids": list(m.slot_ids)})
                for u, r in removed.items()
            ]
            result = OperationResult(m, {}, events)
            names = ", ".join(list(removed)[:3]) + (f" and {len(removed) - 3} more" if len(removed) > 3 else "")
            result.replan = self.replanner.replan(
                m, without(m.slot_ids, list(removed)), removed=dict(removed), reason=f"{names} lost"
            )
            out.append(result)
        return out + idle

    def remove(self, mission_id: str, uav_id: str, reason: str) -> OperationResult:
        """Take ``uav_id`` out of a running mission (e.g. released by an operator) and re-plan the others."""
        m = self.get(mission_id)
        m.require("remove a UAV from", "running")
        if uav_id not in m.slot_ids:
            raise JoinError(f"{uav_id} is not in mission {m.id!r}")
        ev = self.emit("uav.removed", m, {"uav_id": uav_id, "reason": reason, "slot_ids": list(m.slot_ids)})
        out = OperationResult(m, {}, [ev])
        out.replan = self.replanner.replan(m, without(m.slot_ids, [uav_id]), removed={uav_id: reason}, reason=reason)
        return out

    # -- join -------------------------------------------------------------------------------
    def join(self, mission_id: str, uav_id: str) -> OperationResult:
        """Add ``uav_id`` to a draft or running mission, placed by its current bearing (module docstring)."""
        m = self.get(mission_id)
        m.require("join", "draft", "running")
        validate_id(uav_id, what="uav id")
        if uav_id in m.slot_ids or any(u.id == uav_id for u in m.spec.uavs):
            raise JoinError(f"{uav_id} is already in mission {m.id!r}")
        rec = self.registry.get(uav_id)
        if rec is None or rec.last_state is None:
            raise JoinError(f"{uav_id} has not reported a state: its position is unknown")
        if rec.link != "active":
            raise JoinError(f"{uav_id} is {rec.link} ({rec.reason})")
        st = rec.last_state
        if st.mission_id not in (None, m.id) and st.mode in _BUSY_MODES:
            raise JoinError(f"{uav_id} is busy: {st.mode} mission {st.mission_id!r}")
        newcomer = UavSpec(
            id=uav_id,
            position_m=(st.x_m, st.y_m),
            heading_rad=wrap_scalar(st.heading_rad),
            altitude_m=min(max(st.z_m, 0.0), 10000.0),
        )
        now = self.clock.wall_ns()
        if m.state == "draft":
            m.spec = self._spec_or_join_error(m.spec, [*m.spec.uavs, newcomer], None)
            m.updated_ns = now
            return OperationResult(m, {}, [self.emit("uav.joined", m, {"uav_id": uav_id, "uavs": _ids(m.spec)})])
        t_now = m.mission_time_s(now)
        bearings = {u: self.current_bearing_rad(u, m, target_t_s=t_now) for u in [*m.slot_ids, uav_id]}
        unknown = sorted(u for u, b in bearings.items() if b is None)
        if unknown:
            raise JoinError(f"cannot place {uav_id} by bearing: no position for {', '.join(unknown)}")
        known = {u: b for u, b in bearings.items() if b is not None}
        new_ids = insert_by_bearing(m.slot_ids, known, uav_id)
        by_id = {u.id: u for u in m.spec.uavs} | {uav_id: newcomer}
        new_spec = self._spec_or_join_error(m.spec, [by_id[u] for u in new_ids], new_ids)
        plans = plan_formation(m.spec.architecture, new_ids, [known[u] for u in new_ids])
        version = m.version + 1
        candidate = replace(m, spec=new_spec, slot_ids=new_ids, plans=plans, version=version)
        mine = {p.uav_id: p for p in plans}[uav_id]
        first = self.sender.send(uav_id, self._assign(candidate, mine, now))
        if not first.ok:
            ev = self.emit(
                "uav.join_failed", m, {"uav_id": uav_id, "reason": why(first), **results_detail({uav_id: first})}
            )
            return OperationResult(m, {uav_id: first}, [ev], refusal=Refusal(why(first), {uav_id: first}))
        old = {p.uav_id: p for p in m.plans}
        changed = [p for p in plans if p.uav_id != uav_id and differs(old.get(p.uav_id), p)]
        m.spec, m.slot_ids, m.plans, m.version, m.updated_ns = new_spec, new_ids, plans, version, now
        m.removed.pop(uav_id, None)
        results = {uav_id: first, **self.sender.send_all({p.uav_id: self._assign(m, p, now) for p in changed})}
        replanned = self.emit("mission.replanned", m, replan_detail(m, f"{uav_id} joined", {}, results, plans))
        started = self.sender.send(uav_id, self._op(m, "start", now))
        results[uav_id] = started
        out = OperationResult(m, results, [replanned])
        if started.ok:
            m.active.add(uav_id)
            self.replanner.watch_new_neighbours(m, {u: r for u, r in results.items() if u != uav_id}, old)
            self.replanner.watch_new_neighbours(m, {uav_id: started}, None)
            slot = mine.slot
            out.events.append(self.emit("uav.joined", m, {"uav_id": uav_id, "slot": slot, **results_detail(results)}))
        else:
            out.events.append(self.emit("uav.join_failed", m, {"uav_id": uav_id, "reason": why(started)}))
            out.refusal = Refusal(why(started))
            out.replan = self.replanner.replan(
                m, without(m.slot_ids, [uav_id]), removed={uav_id: why(started)}, reason="did not start"
            )
        return out

    # -- abort / complete -------------------------------------------------------------------
    def abort(self, mission_id: str, *, reason: str = "operator") -> OperationResult:
        """Abort a mission that is not finished: ``abort`` to every UAV of its formation."""
        m = self.get(mission_id)
        m.require("abort", "draft", "assigned", "running")
        return self._finish(m, "aborted", "abort", reason)

    def complete(self, mission_id: str) -> OperationResult:
        """Complete a running mission: ``release`` to every UAV of its formation."""
        m = self.get(mission_id)
        m.require("complete", "running")
        return self._finish(m, "completed", "release", "completed")

    def _finish(
        self, m: Mission, state: Literal["aborted", "completed"], op: CommandOp, reason: str
    ) -> OperationResult:
        now = self.clock.wall_ns()
        targets = m.slot_ids if m.state in ("assigned", "running") else []
        results = self.sender.send_all({u: self._op(m, op, now) for u in targets})
        m.state = state
        m.active = set()
        m.updated_ns = now
        ev = self.emit(f"mission.{state}", m, {"reason": reason, **results_detail(results)})
        return OperationResult(m, results, [ev])

    # -- recovery ---------------------------------------------------------------------------
    def recover(self, missions: Iterable[Mission]) -> list[OperationResult]:
        """Take over missions from a store after a restart; reconcile each running one (module docstring).

        Call it after the registry has listened to the fleet for a moment (at least
        ``stale_after_s``): a UAV it has not heard from is not commanded but expected.
        """
        taken = list(missions)
        for m in taken:
            if m.id in self._missions:
                raise ValueError(f"mission {m.id!r} is already managed")
        for m in taken:
            self._missions[m.id] = m
        return [self.reconcile(m.id) for m in taken if m.state == "running"]

    def reconcile(self, mission_id: str) -> OperationResult:
        """Bring a running mission's UAVs back to its plan without touching those already flying it
        (:meth:`server.formation.replan.Replanner.reconcile`)."""
        m = self.get(mission_id)
        m.require("reconcile", "running")
        return self.replanner.reconcile(m)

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

    def _spec_or_join_error(
        self, spec: MissionSpec, uavs: Sequence[UavSpec], slot_ids: Sequence[str] | None
    ) -> MissionSpec:
        try:
            return spec_for(spec, uavs, slot_ids)
        except ValueError as e:
            raise JoinError(f"the mission with {len(uavs)} UAVs is not valid: {reason_of(e)}") from e

    # -- commands and events ----------------------------------------------------------------
    def _assign(self, m: Mission, plan: SlotPlan, now_ns: int) -> Command:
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

    def _op(self, m: Mission, op: CommandOp, now_ns: int) -> Command:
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


def _ids(spec: MissionSpec) -> list[str]:
    return [u.id for u in spec.uavs]


def _or(value: float | None, default: float) -> float:
    return default if value is None else value
