"""Refresh a ring UAV's gap representatives once its new neighbours are heard (CONTROL_SPEC §9.2; DESIGN §1).

An assign gives a ring UAV the continuous representatives of its two gaps (``gap_prev_rad`` /
``gap_next_rad``) from the bearings the ground station knew when it re-planned. Agents keep their gap
reference unset until both neighbours are heard (``uav_agent/engine.py``); this watch re-syncs agents
that adopted a gap too early (older agent versions) and bearings that moved between the re-plan and the
first samples, at the cost of one extra assign per re-linked ring UAV.

After an assign that gives a ring UAV a neighbour it did not have, :class:`GapRefreshWatch` waits until
the UAV has published two states newer than its reply that say it flies the new slot in ``tracking``
mode and is not ``degraded`` (so both neighbours are heard). The manager then sends the same assignment
again, with a new command id and gaps from the current bearings; the agent resets its gap references on
every assign and adopts the given ones at once. UAVs that do not get there within ``timeout_s`` (wall)
are dropped from the watch. A new plan for the mission (version change) replaces earlier watches.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

from server.fleet.registry import FleetRegistry

__all__ = ["GapRefreshWatch", "PendingRefresh"]


@dataclass
class PendingRefresh:
    """One UAV waiting for its gap refresh. Times: agent wall ns, ground-station monotonic s."""

    mission_id: str
    version: int
    uav_id: str
    slot: int
    after_ns: int
    """The agent's reply stamp: only states published after it count."""
    deadline_mono_s: float
    first_good_seq: int | None = None


class GapRefreshWatch:
    """Pending gap refreshes by UAV id (module docstring). Pure logic; not thread-safe."""

    def __init__(self, *, timeout_s: float = 5.0) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be finite and > 0, got {timeout_s}")
        self.timeout_s = timeout_s
        self._pending: dict[str, PendingRefresh] = {}

    def watch(self, mission_id: str, version: int, uav_id: str, slot: int, *, after_ns: int, now_mono_s: float) -> None:
        """Wait for ``uav_id`` to fly ``slot`` of ``mission_id`` (plan ``version``) with fresh neighbours."""
        self._pending[uav_id] = PendingRefresh(mission_id, version, uav_id, slot, after_ns, now_mono_s + self.timeout_s)

    def pending(self) -> list[PendingRefresh]:
        """The UAVs still waited for, by id."""
        return [self._pending[k] for k in sorted(self._pending)]

    def due(self, registry: FleetRegistry, versions: dict[str, int], now_mono_s: float) -> dict[str, list[str]]:
        """UAVs ready for their refresh, by mission id; ready, expired and superseded ones leave the watch.

        ``versions``: the current plan version of every running mission (a watch of another
        version, or of a mission not listed, is dropped).
        """
        ready: dict[str, list[str]] = defaultdict(list)
        for uav_id in sorted(self._pending):
            p = self._pending[uav_id]
            if versions.get(p.mission_id) != p.version or now_mono_s > p.deadline_mono_s:
                del self._pending[uav_id]
                continue
            rec = registry.get(uav_id)
            st = rec.last_state if rec is not None else None
            good = (
                st is not None
                and st.stamp_ns > p.after_ns
                and st.mission_id == p.mission_id
                and st.slot == p.slot
                and st.mode == "tracking"
                and not st.degraded
            )
            if not good or st is None:
                continue
            if p.first_good_seq is None or st.seq < p.first_good_seq:
                p.first_good_seq = st.seq  # (a restarted agent counts from 0 again)
                continue
            if st.seq > p.first_good_seq:
                ready[p.mission_id].append(uav_id)
                del self._pending[uav_id]
        return dict(ready)

    def __len__(self) -> int:
        return len(self._pending)
