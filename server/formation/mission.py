"""A mission as the ground station keeps it: plain data a store can persist (DESIGN §1, §3, §5, §7).

Lifecycle::

    draft ──start──▶ assigned ──▶ running ──complete──▶ completed
      │                 │            │
      └──────abort──────┴────────────┴──abort──▶ aborted

``start`` takes a draft (or an ``assigned`` mission whose start found no UAV to start) to
``assigned`` once at least one UAV acked its assignment and to ``running`` once at least
one acked ``start``. ``completed`` and ``aborted`` are final. An operation that the current
state does not allow raises :class:`MissionStateError` (a ``ValueError``) naming the state.

Plans are :class:`sim_core.formation.SlotPlan` values in slot order. Mission time follows
DESIGN §7: ``t_s = (now_ns - t0_ns) * 1e-9 * time_scale``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final, Literal, TypeAlias

from protocol.mission import MissionSpec
from server.store.errors import MissionNotFound
from sim_core.formation import SlotPlan, graph_of
from sim_core.graph import InformationGraph

__all__ = [
    "MISSION_STATES",
    "Mission",
    "MissionNotFound",
    "MissionState",
    "MissionStateError",
    "plan_detail",
]

MissionState: TypeAlias = Literal["draft", "assigned", "running", "completed", "aborted"]
MISSION_STATES: Final[tuple[MissionState, ...]] = ("draft", "assigned", "running", "completed", "aborted")

_MAX_T_S: Final = 1e12


class MissionStateError(ValueError):
    """An operation the mission's current state does not allow; the message names that state."""

    def __init__(self, mission_id: str, state: MissionState, action: str, allowed: tuple[MissionState, ...]) -> None:
        self.mission_id, self.state, self.action, self.allowed = mission_id, state, action, allowed
        need = " or ".join(allowed) if allowed else "no state"
        super().__init__(f"cannot {action} mission {mission_id!r}: it is {state} (needs {need})")


@dataclass
class Mission:
    """One mission (module docstring). Mutated only by :class:`server.formation.manager.FormationManager`."""

    id: str
    spec: MissionSpec
    """The spec flown now: after a re-plan it lists exactly the UAVs of the formation."""
    state: MissionState = "draft"
    target_id: str = "target-1"
    slot_ids: list[str] = field(default_factory=list)
    """UAV ids in slot order (empty before the first start)."""
    plans: list[SlotPlan] = field(default_factory=list)
    """One plan per slot, in slot order."""
    t0_ns: int | None = None
    """Mission epoch, UNIX ns (None before the first start)."""
    time_scale: float = 1.0
    active: set[str] = field(default_factory=set)
    """UAVs that acked ``start`` and have not been lost or removed since."""
    removed: dict[str, str] = field(default_factory=dict)
    """UAVs taken out of the formation, with the reason (lost, did not start, ...)."""
    version: int = 0
    """Bumped by every new plan (start, re-plan, join)."""
    created_ns: int = 0
    updated_ns: int = 0

    def require(self, action: str, *allowed: MissionState) -> None:
        """Raise :class:`MissionStateError` unless the state is one of ``allowed``."""
        if self.state not in allowed:
            raise MissionStateError(self.id, self.state, action, allowed)

    def plan_of(self, uav_id: str) -> SlotPlan | None:
        """The plan of ``uav_id`` in the current formation, or None."""
        for p in self.plans:
            if p.uav_id == uav_id:
                return p
        return None

    def graph(self) -> InformationGraph:
        """The information graph of the current slot order (CONTROL_SPEC §9.4)."""
        return graph_of(self.spec.architecture, self.slot_ids)

    def mission_time_s(self, now_ns: int) -> float:
        """Mission time at wall ``now_ns`` (0 before the first start), clamped to the wire's ±1e12 s."""
        if self.t0_ns is None:
            return 0.0
        t = (now_ns - self.t0_ns) * 1e-9 * self.time_scale
        return max(-_MAX_T_S, min(_MAX_T_S, t))


def plan_detail(plans: list[SlotPlan]) -> list[dict[str, Any]]:
    """JSON-ready plans for events and the API."""
    return [
        {
            "uav_id": p.uav_id,
            "slot": p.slot,
            "neighbour_ids": list(p.neighbour_ids),
            "spacing_rad": p.spacing_rad,
            "gap_prev_rad": p.gap_prev_rad,
            "gap_next_rad": p.gap_next_rad,
        }
        for p in plans
    ]
