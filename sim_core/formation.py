"""Formation planning: slots, neighbours and spacing for chain and ring (CONTROL_SPEC §9, DESIGN §3).

Pure functions shared by everyone who assigns a formation (``skyring swarm``, the ground
station's formation manager): who sits in which slot, whom each UAV listens to (the edges of
the information graph, a_ij = 1), theta_d, and for the ring the continuous gap
representatives of §9.2. Re-planning helpers remove a lost UAV or insert a joining one by
bearing. No I/O. Plain inputs: a spec's formation is ``plan_formation(*protocol.mission.layout(spec))``.
:class:`SlotPlan` is the planner's output and stays beside it (its ring gaps are these numerics);
the assign builder of the contract reads it by attribute (``protocol.messages.assign_command``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sim_core.angles import TWO_PI
from sim_core.graph import InformationGraph, chain_graph, ring_graph
from sim_core.spacing import continuous_ring_bearings

__all__ = ["SlotPlan", "graph_of", "insert_by_bearing", "plan_formation", "without"]


@dataclass(frozen=True)
class SlotPlan:
    """One UAV's place in the formation."""

    uav_id: str
    slot: int
    neighbour_ids: tuple[str, ...]
    """Chain: (ahead,) or () for the leader; ring: (previous, next), one id when n = 2."""
    spacing_rad: float
    gap_prev_rad: float | None = None
    gap_next_rad: float | None = None


def plan_formation(
    architecture: Literal["chain", "ring"], slot_ids: Sequence[str], bearings_rad: Sequence[float] | None = None
) -> list[SlotPlan]:
    """Plans for UAVs already in slot order; ``bearings_rad`` (same order) gives ring gaps (§9.2).

    theta_d = 2 pi / n. Chain: slot i listens to slot i+1, the last slot leads. Ring: each slot
    listens to both adjacent slots; the gaps are the continuous representatives of the current
    bearings (each in [0, 2 pi) when the order is CCW, shortest steps otherwise).
    """
    n = len(slot_ids)
    if n == 0:
        return []
    if len(set(slot_ids)) != n:
        raise ValueError("slot ids must be unique")
    spacing = TWO_PI / n
    theta = None
    if architecture == "ring" and bearings_rad is not None and n > 1:
        if len(bearings_rad) != n or not all(math.isfinite(b) for b in bearings_rad):
            raise ValueError("bearings_rad must give one finite bearing per slot")
        theta = continuous_ring_bearings(np.asarray(bearings_rad, dtype=float))
    plans = []
    for s, uid in enumerate(slot_ids):
        gp = gn = None
        if architecture == "chain":
            nbs: tuple[str, ...] = (slot_ids[s + 1],) if s < n - 1 else ()
        elif n == 1:
            nbs = ()
        else:
            nbs = (slot_ids[s - 1],) if n == 2 else (slot_ids[s - 1], slot_ids[(s + 1) % n])
            if theta is not None:
                prev_theta = theta[s - 1] - (TWO_PI if s == 0 else 0.0)
                next_theta = theta[s + 1] if s < n - 1 else theta[0] + TWO_PI
                gp, gn = float(theta[s] - prev_theta), float(next_theta - theta[s])
        plans.append(SlotPlan(uid, s, nbs, spacing, gp, gn))
    return plans


def graph_of(architecture: Literal["chain", "ring"], slot_ids: Sequence[str]) -> InformationGraph:
    """The information graph of a formation (§9.4)."""
    return chain_graph(slot_ids) if architecture == "chain" else ring_graph(slot_ids)


def without(slot_ids: Sequence[str], lost: Sequence[str]) -> list[str]:
    """Slot order after losing UAVs: the survivors keep their relative order (re-linked)."""
    gone = set(lost)
    return [u for u in slot_ids if u not in gone]


def insert_by_bearing(slot_ids: Sequence[str], bearings_rad: Mapping[str, float], new_id: str) -> list[str]:
    """Insert a joining UAV into a CCW slot order where its bearing falls (ties: after).

    ``bearings_rad`` holds the current bearing (any representative) of every UAV in
    ``slot_ids`` and of ``new_id``.
    """
    if new_id in slot_ids:
        raise ValueError(f"{new_id} is already in the formation")
    if not slot_ids:
        return [new_id]
    b0 = bearings_rad[slot_ids[0]]

    def rel(u: str) -> float:
        return (bearings_rad[u] - b0) % TWO_PI

    target = rel(new_id)
    out = list(slot_ids)
    for k in range(1, len(out)):
        if target < rel(out[k]):
            out.insert(k, new_id)
            return out
    out.append(new_id)
    return out
