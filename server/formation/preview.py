"""What-if: the formation a running mission would fly if some of its UAVs left it (CONTROL_SPEC §9).

:func:`preview_removal` answers, without changing the mission, what a release (or a loss) of
``uav_ids`` would make of it: the same :func:`server.formation.replan.new_formation` the re-plan
calls on the survivors (:func:`sim_core.formation.without`: they keep their relative slot order,
the chain is re-linked, the ring closes over the gap, theta_d = 2 pi / (n - 1)), the survivors'
positions now and the target's, for a convergence prediction. Positions are local ENU metres;
bearings radians from +x counter-clockwise. Call it on the manager's owner thread (it reads the
fleet registry).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from server.fleet.registry import FleetRegistry
from server.formation.mission import Mission
from server.formation.outcomes import reason_of
from server.formation.replan import NewFormation, new_formation
from sim_core.formation import without
from sim_core.kinematics import track_position

__all__ = ["RemovalPreview", "preview_removal"]

Outcome = Literal["replanned", "replan_failed", "aborted"]


@dataclass(frozen=True)
class RemovalPreview:
    """What :func:`preview_removal` answers (module docstring)."""

    mission_id: str
    version: int
    """The mission's plan version the preview was made from (a re-plan since makes it stale)."""
    removed: list[str]
    outcome: Outcome
    """replanned: the survivors fly ``formation``; replan_failed: they cannot fly the spec
    (``error`` says why; the real re-plan would emit ``mission.replan_failed``); aborted: no UAV left."""
    formation: NewFormation | None
    error: str | None
    positions_m: list[tuple[float, float]] | None
    """Each survivor's last reported position (slot order, ENU m); None when one has none."""
    target_m: tuple[float, float]
    """The target's position from the spec's track at mission time ``t_s`` (ENU m)."""
    t_s: float
    """Mission time of the preview (s)."""


def preview_removal(registry: FleetRegistry, m: Mission, uav_ids: Sequence[str], now_ns: int) -> RemovalPreview:
    """The formation ``m`` would fly without ``uav_ids`` at wall ``now_ns`` (module docstring).

    ``m`` must be running (:class:`~server.formation.mission.MissionStateError`) and every id of
    ``uav_ids`` in its formation (ValueError naming the first that is not).
    """
    m.require("preview a release from", "running")
    gone = list(dict.fromkeys(uav_ids))
    for u in gone:
        if u not in m.slot_ids:
            raise ValueError(f"uav_ids: {u} is not in the formation of mission {m.id!r}")
    survivors = without(m.slot_ids, gone)
    t_s = m.mission_time_s(now_ns)
    t = m.spec.target
    tx, ty = track_position(t_s, position_m=t.position_m, velocity_mps=t.velocity_mps)
    target = (float(tx), float(ty))

    def answer(outcome: Outcome, formation: NewFormation | None = None, error: str | None = None) -> RemovalPreview:
        positions = _positions(registry, survivors) if formation is not None else None
        return RemovalPreview(m.id, m.version, gone, outcome, formation, error, positions, target, t_s)

    if not survivors:
        return answer("aborted")
    try:
        return answer("replanned", new_formation(registry, m, survivors, now_ns))
    except ValueError as e:
        return answer("replan_failed", error=reason_of(e))


def _positions(registry: FleetRegistry, ids: Sequence[str]) -> list[tuple[float, float]] | None:
    """The last reported (x, y) of each of ``ids`` (ENU m), or None when one has no state."""
    out = []
    for u in ids:
        rec = registry.get(u)
        st = rec.last_state if rec is not None else None
        if st is None:
            return None
        out.append((st.x_m, st.y_m))
    return out
