"""A UAV joins a mission (DESIGN §1, §7; CONTROL_SPEC §9): :func:`join`, an operation of the formation manager.

The newcomer is placed by its current bearing (:func:`sim_core.formation.insert_by_bearing`) and
told first: if it does not take its assignment nothing else changes (``uav.join_failed``, a
:class:`~server.formation.outcomes.Refusal`). Then the members whose slot, neighbours or spacing
changed are re-assigned (``mission.replanned``), and the newcomer is started (``uav.joined``); a
newcomer that does not take the start is re-planned away again. A draft mission only gains the
UAV in its spec. Refusals before any command (:class:`~server.formation.outcomes.JoinError`): the
UAV is in the mission already, has not reported a state, is not ``active``, flies another mission,
or the spec with it is not valid.

An :data:`~server.formation.ops.Op`: it yields its command batches and runs on the manager's owner
thread between them (:mod:`server.formation.ops`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from protocol import validate_id
from protocol.mission import MissionSpec, UavSpec
from server.formation.ops import Batch, Op
from server.formation.outcomes import JoinError, OperationResult, Refusal, reason_of, results_detail, why
from server.formation.replan import differs, replan_detail, spec_for
from sim_core.angles import wrap_scalar
from sim_core.formation import insert_by_bearing, plan_formation, without

if TYPE_CHECKING:
    from server.formation.manager import FormationManager

__all__ = ["BUSY_MODES", "join"]

BUSY_MODES = ("assigned", "tracking", "hold")
"""Modes of a UAV busy with a mission: it cannot join another."""


def join(manager: FormationManager, mission_id: str, uav_id: str) -> Op[OperationResult]:
    """Add ``uav_id`` to ``mission_id`` (draft or running), placed by its current bearing (module docstring)."""
    m = manager.get(mission_id)
    m.require("join", "draft", "running")
    validate_id(uav_id, what="uav id")
    if uav_id in m.slot_ids or any(u.id == uav_id for u in m.spec.uavs):
        raise JoinError(f"{uav_id} is already in mission {m.id!r}")
    rec = manager.registry.get(uav_id)
    if rec is None or rec.last_state is None:
        raise JoinError(f"{uav_id} has not reported a state: its position is unknown")
    if rec.link != "active":
        raise JoinError(f"{uav_id} is {rec.link} ({rec.reason})")
    st = rec.last_state
    if st.mission_id not in (None, m.id) and st.mode in BUSY_MODES:
        raise JoinError(f"{uav_id} is busy: {st.mode} mission {st.mission_id!r}")
    newcomer = UavSpec(
        id=uav_id,
        position_m=(st.x_m, st.y_m),
        heading_rad=wrap_scalar(st.heading_rad),
        altitude_m=min(max(st.z_m, 0.0), 10000.0),
    )
    now = manager.clock.wall_ns()
    if m.state == "draft":
        m.spec = _spec_or_join_error(m.spec, [*m.spec.uavs, newcomer], None)
        m.updated_ns = now
        return OperationResult(m, {}, [manager.emit("uav.joined", m, {"uav_id": uav_id, "uavs": _ids(m.spec)})])
    t_now = m.mission_time_s(now)
    bearings = {u: manager.current_bearing_rad(u, m, target_t_s=t_now) for u in [*m.slot_ids, uav_id]}
    unknown = sorted(u for u, b in bearings.items() if b is None)
    if unknown:
        raise JoinError(f"cannot place {uav_id} by bearing: no position for {', '.join(unknown)}")
    known = {u: b for u, b in bearings.items() if b is not None}
    new_ids = insert_by_bearing(m.slot_ids, known, uav_id)
    by_id = {u.id: u for u in m.spec.uavs} | {uav_id: newcomer}
    new_spec = _spec_or_join_error(m.spec, [by_id[u] for u in new_ids], new_ids)
    plans = plan_formation(m.spec.architecture, new_ids, [known[u] for u in new_ids])
    version = m.version + 1
    candidate = replace(m, spec=new_spec, slot_ids=new_ids, plans=plans, version=version)
    mine = {p.uav_id: p for p in plans}[uav_id]
    first = (yield Batch({uav_id: manager.assign_command(candidate, mine, now)}))[uav_id]
    if not first.ok:
        ev = manager.emit(
            "uav.join_failed", m, {"uav_id": uav_id, "reason": why(first), **results_detail({uav_id: first})}
        )
        return OperationResult(m, {uav_id: first}, [ev], refusal=Refusal(why(first), {uav_id: first}))
    old = {p.uav_id: p for p in m.plans}
    changed = [p for p in plans if p.uav_id != uav_id and differs(old.get(p.uav_id), p)]
    m.spec, m.slot_ids, m.plans, m.version, m.updated_ns = new_spec, new_ids, plans, version, now
    m.removed.pop(uav_id, None)
    results = {uav_id: first, **(yield Batch({p.uav_id: manager.assign_command(m, p, now) for p in changed}))}
    replanned = manager.emit("mission.replanned", m, replan_detail(m, f"{uav_id} joined", {}, results, plans))
    started = (yield Batch({uav_id: manager.op_command(m, "start", now)}))[uav_id]
    results[uav_id] = started
    out = OperationResult(m, results, [replanned])
    if started.ok:
        m.active.add(uav_id)
        manager.replanner.watch_new_neighbours(m, {u: r for u, r in results.items() if u != uav_id}, old)
        manager.replanner.watch_new_neighbours(m, {uav_id: started}, None)
        detail = {"uav_id": uav_id, "slot": mine.slot, **results_detail(results)}
        out.events.append(manager.emit("uav.joined", m, detail))
    else:
        out.events.append(manager.emit("uav.join_failed", m, {"uav_id": uav_id, "reason": why(started)}))
        out.refusal = Refusal(why(started))
        out.replan = yield from manager.replanner.replan(
            m, without(m.slot_ids, [uav_id]), removed={uav_id: why(started)}, reason="did not start"
        )
    return out


def _spec_or_join_error(spec: MissionSpec, uavs: Sequence[UavSpec], slot_ids: Sequence[str] | None) -> MissionSpec:
    try:
        return spec_for(spec, uavs, slot_ids)
    except ValueError as e:
        raise JoinError(f"the mission with {len(uavs)} UAVs is not valid: {reason_of(e)}") from e


def _ids(spec: MissionSpec) -> list[str]:
    return [u.id for u in spec.uavs]
