"""Re-planning a formation: after a loss or a removal, at recovery, for the ring gap refresh (CONTROL_SPEC §9).

:class:`Replanner` is the part of :class:`server.formation.manager.FormationManager` that changes a
running formation: :meth:`~Replanner.replan` (new plans for the remaining UAVs, assignments to
those whose slot, neighbours or spacing changed), :meth:`~Replanner.reconcile` (a mission taken
over after a restart) and :meth:`~Replanner.poll` / :meth:`~Replanner.watch_new_neighbours` (ring
UAVs given a new neighbour get the same assignment again with fresh gap representatives once
they hear it, :mod:`server.formation.regap`). It builds no command itself: the manager's
``assign`` and ``op`` do.

The functions are pure, of a mission (:class:`~server.formation.mission.Mission`), a spec and the
fleet registry's last states. Bearings are radians from +x counter-clockwise (ENU), any
representative, of a UAV's position seen from the mission's target track; spacing in radians.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, wait
from dataclasses import dataclass, replace
from functools import partial
from typing import Any, Final

from protocol import Command, CommandOp, GcsEvent
from protocol.mission import MissionSpec, UavSpec, slot_order
from server.clock import Clock
from server.fleet.commands import CommandSender, UavResult
from server.fleet.registry import FleetRegistry
from server.formation.dispatch import Dispatcher
from server.formation.mission import Mission, plan_detail
from server.formation.ops import Batch, Op
from server.formation.outcomes import OperationResult, reason_of, results_detail
from server.formation.regap import GapRefreshWatch
from sim_core.formation import SlotPlan, plan_formation, without
from sim_core.kinematics import track_position

__all__ = [
    "NewFormation",
    "Replanner",
    "current_bearing_rad",
    "current_bearings",
    "differs",
    "fresh_gaps",
    "new_formation",
    "replan_detail",
    "spec_for",
]

log = logging.getLogger("skyring.server.replan")

_FLYING_MODES: Final = ("tracking", "hold")
"""Modes in which a UAV still flies (or holds) its mission: recovery does not re-assign it."""


def current_bearing_rad(registry: FleetRegistry, uav_id: str, m: Mission, *, target_t_s: float) -> float | None:
    """Bearing (rad from +x CCW, any representative) of ``uav_id`` seen from ``m``'s target, from its last state.

    A state of this mission carries the agent's own bearing; otherwise the bearing of the
    reported position from the spec's target track at mission time ``target_t_s``.
    None without a state (or exactly on the target).
    """
    rec = registry.get(uav_id)
    st = rec.last_state if rec is not None else None
    if st is None:
        return None
    if st.mission_id == m.id and st.bearing_rad is not None:
        return st.bearing_rad
    t = m.spec.target
    tx, ty = track_position(target_t_s, position_m=t.position_m, velocity_mps=t.velocity_mps)
    dx, dy = st.x_m - tx, st.y_m - ty
    if math.hypot(dx, dy) < 1e-9:
        return None
    return math.atan2(dy, dx)


def current_bearings(registry: FleetRegistry, m: Mission, ids: Sequence[str], now_ns: int) -> list[float] | None:
    """The current bearing of each of ``ids`` at wall ``now_ns``, or None when any is unknown."""
    t_now = m.mission_time_s(now_ns)
    out = [current_bearing_rad(registry, u, m, target_t_s=t_now) for u in ids]
    if any(b is None for b in out):
        return None  # stale representatives would be worse than the agents' [0, 2 pi) default
    return [b for b in out if b is not None]


def fresh_gaps(registry: FleetRegistry, m: Mission, now_ns: int) -> list[SlotPlan]:
    """The mission's plans with ring gaps from the current bearings (none when some are unknown)."""
    bearings = current_bearings(registry, m, m.slot_ids, now_ns)
    if bearings is not None:
        return plan_formation(m.spec.architecture, m.slot_ids, bearings)
    return [replace(p, gap_prev_rad=None, gap_next_rad=None) for p in m.plans]


def spec_for(spec: MissionSpec, uavs: Sequence[UavSpec], slot_ids: Sequence[str] | None) -> MissionSpec:
    """``spec`` with exactly ``uavs``, re-validated (feasibility included; ValueError naming the condition).

    With ``slot_ids``, the spec keeps its ``ordering`` if that reproduces the slot order and
    is switched to ``as_listed`` (UAVs listed in slot order) otherwise, so
    ``plan_formation(*layout(spec))`` always gives the formation flown.
    """
    candidate = spec.model_copy(update={"uavs": list(uavs)})
    # model_validate of a model instance does not re-validate it: validate its data
    new = MissionSpec.model_validate(candidate.model_dump())
    if slot_ids is not None and [new.uavs[i].id for i in slot_order(new)] != list(slot_ids):
        new = MissionSpec.model_validate({**new.model_dump(), "ordering": "as_listed"})
    return new


@dataclass(frozen=True)
class NewFormation:
    """A re-plan's formation before anyone is told of it (:func:`new_formation`)."""

    spec: MissionSpec
    """The spec the remaining UAVs fly: exactly them, in slot order when the ordering would not reproduce it."""
    slot_ids: list[str]
    plans: list[SlotPlan]
    """One plan per slot, in slot order; ring gaps from the current bearings (None when some are unknown)."""


def new_formation(registry: FleetRegistry, m: Mission, new_ids: Sequence[str], now_ns: int) -> NewFormation:
    """The formation of ``new_ids`` (slot order, non-empty, UAVs of ``m``'s spec) at wall ``now_ns`` (§9).

    The one computation behind both a re-plan (:meth:`Replanner.replan`) and its preview
    (:func:`server.formation.preview.preview_removal`), so they cannot disagree. ``m`` is not
    changed. ValueError naming the violated condition when the remaining UAVs cannot fly the
    spec (the re-plan's ``mission.replan_failed``).
    """
    by_id = {u.id: u for u in m.spec.uavs}
    spec = spec_for(m.spec, [by_id[u] for u in new_ids], new_ids)
    bearings = current_bearings(registry, m, new_ids, now_ns)
    return NewFormation(spec, list(new_ids), plan_formation(m.spec.architecture, new_ids, bearings))


def differs(old: SlotPlan | None, new: SlotPlan) -> bool:
    """Whether a UAV needs a new assignment: slot, neighbours or spacing changed (or it is new)."""
    return (
        old is None
        or old.slot != new.slot
        or tuple(old.neighbour_ids) != tuple(new.neighbour_ids)
        or not math.isclose(old.spacing_rad, new.spacing_rad, rel_tol=0.0, abs_tol=1e-12)
    )


def replan_detail(
    m: Mission, reason: str, removed: dict[str, str], results: dict[str, UavResult], plans: list[SlotPlan]
) -> dict[str, Any]:
    """The detail of a ``mission.replanned`` event: the new formation, who was removed, who kept their plan."""
    spacing = plans[0].spacing_rad if plans else 0.0
    return {
        "reason": reason,
        "version": m.version,
        "slot_ids": list(m.slot_ids),
        "spacing_rad": spacing,
        "spacing_deg": math.degrees(spacing),
        "removed": removed,
        "unchanged": [p.uav_id for p in plans if p.uav_id not in results],
        "plans": plan_detail(plans),
        "edges": [list(e) for e in m.graph().edges()],
        **results_detail(results),
    }


@dataclass
class _Refresh:
    """One gap-refresh batch in flight: its results, the mission and plan version it was made for."""

    future: Future[dict[str, UavResult]]
    mission: Mission
    version: int
    plans: list[SlotPlan]


class Replanner:
    """Re-plans a mission's formation and yields the assignments it changes (module docstring).

    Part of :class:`~server.formation.manager.FormationManager`, which builds it with its own
    command builders (``assign``: a UAV's assignment; ``op``: a bare command such as ``start``),
    its ``emit`` and the ring gap refresh ``watch`` (None: no refresh). :meth:`replan` and
    :meth:`reconcile` are operations (:mod:`server.formation.ops`): they yield their command
    batches. Not thread-safe: the manager's owner thread calls it.
    """

    def __init__(
        self,
        registry: FleetRegistry,
        clock: Clock,
        sender: CommandSender,
        *,
        assign: Callable[[Mission, SlotPlan, int], Command],
        op: Callable[[Mission, CommandOp, int], Command],
        emit: Callable[[str, Mission | None, dict[str, Any]], GcsEvent],
        watch: GapRefreshWatch | None,
        dispatcher: Dispatcher | None = None,
    ) -> None:
        self.registry = registry
        self.clock = clock
        self.sender = sender
        self._assign = assign
        self._op = op
        self._emit = emit
        self.watch = watch
        self.dispatcher = dispatcher if dispatcher is not None else Dispatcher("skyring-regap")
        """Sends the gap refreshes (:meth:`poll`) so that the manager's loop never waits on the fleet."""
        self._inflight: list[_Refresh] = []

    def replan(self, m: Mission, new_ids: list[str], *, removed: dict[str, str], reason: str) -> Op[OperationResult]:
        """New plans for ``new_ids`` (slot order); assign the UAVs whose plan changed. No UAV left aborts
        the mission; a spec that the remaining UAVs cannot fly is a ``mission.replan_failed``. An
        operation (:mod:`server.formation.ops`): the plan is the mission's before its batch goes out."""
        now = self.clock.wall_ns()
        m.removed.update(removed)
        m.active -= set(removed)
        m.updated_ns = now
        if not new_ids:
            m.state, m.slot_ids, m.plans, m.active = "aborted", [], [], set()
            ev = self._emit("mission.aborted", m, {"reason": f"no UAV left ({reason})", "removed": removed})
            return OperationResult(m, {}, [ev])
        try:
            formation = new_formation(self.registry, m, new_ids, self.clock.wall_ns())
        except ValueError as e:
            detail = {"reason": reason, "error": reason_of(e), "removed": removed}
            return OperationResult(m, {}, [self._emit("mission.replan_failed", m, detail)])
        plans = formation.plans
        old = {p.uav_id: p for p in m.plans}
        changed = [p for p in plans if differs(old.get(p.uav_id), p)]
        m.spec, m.slot_ids, m.plans = formation.spec, formation.slot_ids, plans
        m.version += 1
        results = yield Batch({p.uav_id: self._assign(m, p, now) for p in changed})
        self.watch_new_neighbours(m, results, old)
        ev = self._emit("mission.replanned", m, replan_detail(m, reason, removed, results, plans))
        return OperationResult(m, results, [ev])

    def reconcile(self, m: Mission) -> Op[OperationResult]:
        """Bring a running mission's UAVs back to its plan without touching those already flying it:
        lost UAVs are re-planned away, unheard ones expected, the others assigned and started again
        (an operation, :mod:`server.formation.ops`)."""
        now = self.clock.wall_ns()
        flying: list[str] = []
        unheard: list[str] = []
        lost: dict[str, str] = {}
        todo: list[str] = []
        for u in m.slot_ids:
            rec = self.registry.get(u)
            if rec is not None and (rec.token is False or rec.link == "lost"):
                lost[u] = rec.reason or "lost"
            elif rec is None or rec.last_state is None:
                self.registry.expect(u)
                unheard.append(u)
            elif _flies(rec.last_state.mission_id, rec.last_state.mode, rec.last_state.slot, m, u):
                flying.append(u)
            else:
                todo.append(u)
        plans = {p.uav_id: p for p in fresh_gaps(self.registry, m, self.clock.wall_ns())}
        results = yield Batch({u: self._assign(m, plans[u], now) for u in todo})
        acked = [u for u in todo if results[u].ok]
        results.update((yield Batch({u: self._op(m, "start", now) for u in acked})))
        started = [u for u in acked if results[u].op == "start" and results[u].ok]
        m.active = set(flying) | set(started) | (m.active & set(unheard))
        self.watch_new_neighbours(m, {u: results[u] for u in started}, None)
        m.updated_ns = now
        ev = self._emit(
            "mission.recovered",
            m,
            {"flying": flying, "restarted": started, "not_heard": unheard, "lost": lost, **results_detail(results)},
        )
        out = OperationResult(m, results, [ev])
        if lost:
            for u, reason in lost.items():
                out.events.append(self._emit("uav.lost", m, {"uav_id": u, "reason": reason}))
            out.replan = yield from self.replan(
                m, without(m.slot_ids, list(lost)), removed=lost, reason="lost before recovery"
            )
        return out

    def poll(self, missions: Mapping[str, Mission], now_mono_s: float | None = None) -> list[OperationResult]:
        """Send the gap refreshes that are due among ``missions`` (by id; :mod:`server.formation.regap`)
        without waiting for the fleet: the assignments go out on :attr:`dispatcher`, and a later call
        returns their results (a ``mission.gaps_refreshed`` event each), once every UAV of the batch
        answered or ran out of attempts. A batch whose mission was re-planned (or stopped running) in
        the meantime is dropped: its plans are not the mission's any more, and its commands not sent
        yet are not sent at all (:data:`server.fleet.commands.SUPERSEDED`)."""
        out = self._collect()
        watch = self.watch
        if watch is None or not len(watch):
            return out
        now = self.clock.monotonic_s() if now_mono_s is None else now_mono_s
        versions = {m.id: m.version for m in missions.values() if m.state == "running"}
        for mission_id, uav_ids in watch.due(self.registry, versions, now).items():
            m = missions[mission_id]
            fresh = {p.uav_id: p for p in fresh_gaps(self.registry, m, self.clock.wall_ns())}
            uav_ids = [u for u in uav_ids if u in fresh]
            if not uav_ids:
                continue
            wall = self.clock.wall_ns()
            commands = {u: self._assign(m, fresh[u], wall) for u in uav_ids}
            version = m.version

            def still_valid(m: Mission = m, version: int = version) -> bool:
                return m.version == version and m.state == "running"

            future = self.dispatcher.submit(partial(self.sender.send_all, commands, still_valid=still_valid))
            self._inflight.append(_Refresh(future, m, version, [fresh[u] for u in uav_ids]))
        return out

    def _collect(self) -> list[OperationResult]:
        """The gap-refresh batches that are done (see :meth:`poll`)."""
        out: list[OperationResult] = []
        pending: list[_Refresh] = []
        for job in self._inflight:
            if not job.future.done():
                pending.append(job)
                continue
            m = job.mission
            try:
                results = job.future.result()
            except Exception as e:  # logged by the dispatcher; the watch is over for these UAVs
                log.warning("gap refresh of %s failed: %s", m.id, e)
                continue
            if m.version != job.version or m.state != "running":
                continue
            fresh = {p.uav_id: p for p in job.plans}
            m.plans = [fresh[p.uav_id] if p.uav_id in results else p for p in m.plans]
            detail = {
                "reason": "new neighbours heard: ring gaps re-initialised from the current bearings",
                "plans": plan_detail(job.plans),
                **results_detail(results),
            }
            out.append(OperationResult(m, results, [self._emit("mission.gaps_refreshed", m, detail)]))
        self._inflight = pending
        return out

    def in_flight(self) -> int:
        """Gap-refresh batches sent whose results :meth:`poll` has not returned yet."""
        return len(self._inflight)

    def settle(self, timeout_s: float) -> bool:
        """Wait (at most ``timeout_s``) until every batch in flight is done; whether they all are.
        The next :meth:`poll` returns their results."""
        pending = [j.future for j in self._inflight]
        return not pending or not wait(pending, timeout=timeout_s).not_done

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the dispatcher (the batches queued finish first, at most ``timeout_s``)."""
        self.dispatcher.close(timeout_s)

    def watch_new_neighbours(self, m: Mission, results: dict[str, UavResult], old: dict[str, SlotPlan] | None) -> None:
        """Watch ring UAVs that acked an assignment with a neighbour they did not have (``old``: plans before)."""
        if self.watch is None or m.spec.architecture != "ring":
            return
        now = self.clock.monotonic_s()
        for u, r in results.items():
            plan = m.plan_of(u)
            if not r.ok or plan is None:
                continue
            before = old.get(u) if old is not None else None
            if before is not None and set(plan.neighbour_ids) <= set(before.neighbour_ids):
                continue
            after = r.stamp_ns if r.stamp_ns is not None else self.clock.wall_ns()
            self.watch.watch(m.id, m.version, u, plan.slot, after_ns=after, now_mono_s=now)


def _flies(mission_id: str | None, mode: str, slot: int | None, m: Mission, uav_id: str) -> bool:
    """Whether a UAV's last state says it flies ``m`` in its planned slot (recovery leaves it alone)."""
    plan = m.plan_of(uav_id)
    return mission_id == m.id and mode in _FLYING_MODES and plan is not None and slot == plan.slot
