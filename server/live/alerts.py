"""The alert book of one mission's live monitor (DESIGN §1 "alerts"): raise, update and clear
alerts with hysteresis, so a 10 Hz telemetry feed does not spam events.

Pure logic, no I/O: :class:`~server.live.monitor.MissionMonitor` owns one :class:`AlertBook` and
feeds it the arrays of each update (formation UAVs in slot order; ENU metres, m/s, rad/s,
mission seconds). Alerts, one per (kind, set of UAVs):

* ``separation`` — a pair with horizontal distance < H and vertical distance < V (UAVs on separate
  altitude layers do not alert, CONTROL_SPEC §11.12); cleared only when horizontal > 1.1 H or
  vertical > 1.1 V. The pairs come from :func:`sim_core.metrics.close_pairs` (exact, no n^2 matrix);
* ``constraint`` — airspeed outside ``[airspeed_min_mps, airspeed_max_mps]`` or
  ``|turn_rate_radps| > turn_rate_max_radps`` (CONTROL_SPEC §2, S-2/S-3) by more than
  ``constraint_tolerance`` (m/s, rad/s), judged only for UAVs flying the mission (tracking, hold);
* ``link`` — the UAV's link is ``stale`` or ``lost`` (server.fleet.registry);
* ``degraded`` — the state says ``degraded``: the agent lacks some input, e.g. a neighbour's state;
* ``implausible_state`` — states of the UAV were quarantined as implausible (issue 15: impossible
  motion, ``seq`` far back, ``t_s`` jump; :class:`server.ingest.states.StateGate`): raised once per
  episode (the fleet registry holds a UAV implausible for a few wall seconds after each quarantine),
  naming the UAV and the kind of the last one.

``constraint``, ``link``, ``degraded`` and ``implausible_state`` clear once their condition has been observed absent for
``clear_after_s`` mission seconds. An alert whose UAV sends nothing (no state; no link entry) keeps
its status: nothing is observed, nothing changes. While an alert stays raised its ``detail`` may be
updated without an event (a constraint's numbers), except a link alert whose link changes (stale ->
lost, lost -> stale): that is an ``alert.updated`` event, so a lost link is announced as such.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Final, Literal, TypeAlias

import numpy as np
from numpy.typing import NDArray

from protocol.messages import UavState
from protocol.mission import MissionSpec
from server.fleet.registry import LinkState
from sim_core.metrics import close_pairs

__all__ = ["ALERT_KINDS", "SEPARATION_CLEAR_FACTOR", "AlertBook", "AlertKind", "Event"]

F64 = NDArray[np.float64]
AlertKind: TypeAlias = Literal["separation", "constraint", "link", "degraded", "implausible_state"]
ALERT_KINDS: Final[tuple[AlertKind, ...]] = ("separation", "constraint", "link", "degraded", "implausible_state")
Event: TypeAlias = tuple[str, dict[str, Any]]
"""(event type, JSON-ready detail), e.g. ``("alert.raised", {...})``."""

SEPARATION_CLEAR_FACTOR: Final = 1.1
"""A separation alert clears only beyond 1.1 H horizontally or 1.1 V vertically."""
HOLD_EPS_S: Final = 1e-9
"""Slack on mission-time comparisons (hold and clear durations)."""
_JUDGED_MODES: Final = ("tracking", "hold")
"""Modes whose airspeed and turn rate are checked against the spec's limits."""

_AlertKey: TypeAlias = tuple[str, tuple[str, ...]]


def parked(st: UavState, mission_id: str | None) -> bool:
    """A vehicle of mission ``mission_id`` held at its start point before t0 (DESIGN §7: ``t_s < 0``)."""
    return (
        mission_id is not None
        and st.mission_id == mission_id
        and st.t_s < 0.0
        and st.airspeed_mps == 0.0
        and st.turn_rate_radps == 0.0
    )


class AlertBook:
    """The raised alerts of one formation and their hysteresis (see the module docstring).

    ``slot_ids`` (slot order) is set by the owner with :meth:`set_formation`; the update methods
    take arrays indexed by slot and append their events to ``out``. Not thread-safe.
    """

    def __init__(
        self,
        *,
        separation_horizontal_m: float,
        separation_vertical_m: float,
        constraint_tolerance: float,
        clear_after_s: float,
    ) -> None:
        self.separation_horizontal_m = separation_horizontal_m
        self.separation_vertical_m = separation_vertical_m
        self.constraint_tolerance = constraint_tolerance
        self.clear_after_s = clear_after_s
        self._alerts: dict[_AlertKey, dict[str, Any]] = {}
        self._last_bad_t: dict[_AlertKey, float] = {}
        self.slot_ids: list[str] = []
        self._index: dict[str, int] = {}

    def set_formation(self, slot_ids: Sequence[str]) -> None:
        """The formation's UAVs in slot order (the arrays of the update methods follow it)."""
        self.slot_ids = list(slot_ids)
        self._index = {u: s for s, u in enumerate(self.slot_ids)}

    def raised(self) -> list[dict[str, Any]]:
        """The raised alerts, JSON-ready."""
        return list(self._alerts.values())

    def drop_departed(self, links: Mapping[str, LinkState] | None, t_s: float, out: list[Event]) -> None:
        """Clear the alerts naming a UAV no longer in the formation; a link alert of a UAV whose
        link is ``lost`` in ``links`` is updated to ``lost`` first (an ``alert.updated`` event)."""
        for key in [k for k in self._alerts if any(u not in self._index for u in k[1])]:
            alert = self._alerts[key]
            if key[0] == "link" and links is not None and links.get(key[1][0]) == "lost" and alert["link"] != "lost":
                alert.update(detail="link lost", link="lost")
                out.append(("alert.updated", {**alert, "uav_ids": list(key[1]), "t_s": t_s}))
            self._clear(key, t_s, "left the formation", out)

    # --- raise / clear ------------------------------------------------------------------------

    def _raise(self, key: _AlertKey, t_s: float, detail: str, extra: dict[str, Any], out: list[Event]) -> None:
        alert = {"kind": key[0], "uav_ids": list(key[1]), "detail": detail, "raised_at_s": t_s, **extra}
        self._alerts[key] = alert
        self._last_bad_t[key] = t_s
        out.append(("alert.raised", {**alert, "uav_ids": list(key[1]), "t_s": t_s}))

    def _clear(self, key: _AlertKey, t_s: float, reason: str, out: list[Event]) -> None:
        alert = self._alerts.pop(key)
        self._last_bad_t.pop(key, None)
        out.append(
            (
                "alert.cleared",
                {
                    "kind": key[0],
                    "uav_ids": list(key[1]),
                    "detail": reason,
                    "raised_at_s": alert["raised_at_s"],
                    "t_s": t_s,
                },
            )
        )

    def _observe(
        self, key: _AlertKey, bad: bool, t_s: float, detail: str, extra: dict[str, Any], out: list[Event]
    ) -> None:
        """Time-hysteresis alert (constraint, link, degraded): raise at once, clear after ``clear_after_s``."""
        alert = self._alerts.get(key)
        if bad:
            if alert is None:
                self._raise(key, t_s, detail, extra, out)
                return
            self._last_bad_t[key] = t_s
            if alert["detail"] != detail:
                self._alerts[key] = {**alert, "detail": detail, **extra}
        elif alert is not None and t_s - self._last_bad_t.get(key, t_s) >= self.clear_after_s - HOLD_EPS_S:
            self._clear(key, t_s, f"{key[0]} condition absent for {self.clear_after_s:g} s", out)

    # --- the four kinds -----------------------------------------------------------------------

    def update_separation(
        self, x: F64, y: F64, z: F64, present: NDArray[np.bool_], t_s: float, out: list[Event]
    ) -> float | None:
        """Raise new separation alerts, clear raised ones beyond the hysteresis; the min separation (m)."""
        valid = present & np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
        idx = np.flatnonzero(valid)
        H, V = self.separation_horizontal_m, self.separation_vertical_m
        min_sep, pi, pj = close_pairs(x[idx], y[idx], z[idx], horizontal_m=H, vertical_m=V)
        ids = self.slot_ids
        now: set[_AlertKey] = set()
        for a, b in zip(idx[pi].tolist(), idx[pj].tolist(), strict=True):
            ua, ub = ids[a], ids[b]
            key: _AlertKey = ("separation", (ua, ub) if ua < ub else (ub, ua))
            now.add(key)
            if key not in self._alerts:
                h = math.hypot(x[a] - x[b], y[a] - y[b])
                v = abs(z[a] - z[b])
                self._raise(
                    key,
                    t_s,
                    f"horizontal {h:.1f} m < {H:g} m and vertical {v:.1f} m < {V:g} m",
                    {"horizontal_m": h, "vertical_m": v},
                    out,
                )
        for key in [k for k in self._alerts if k[0] == "separation" and k not in now]:
            sa, sb = self._index[key[1][0]], self._index[key[1][1]]
            if not (valid[sa] and valid[sb]):
                continue  # not observed: keep the alert
            h = math.hypot(x[sa] - x[sb], y[sa] - y[sb])
            v = abs(z[sa] - z[sb])
            if h > SEPARATION_CLEAR_FACTOR * H or v > SEPARATION_CLEAR_FACTOR * V:
                self._clear(key, t_s, f"separated: horizontal {h:.1f} m, vertical {v:.1f} m", out)
        return min_sep if math.isfinite(min_sep) else None

    def _constraint_detail(self, spec: MissionSpec, airspeed: float, turn_rate: float) -> str:
        tol = self.constraint_tolerance
        parts = []
        if airspeed > spec.airspeed_max_mps + tol:
            parts.append(f"airspeed {airspeed:.2f} m/s above max {spec.airspeed_max_mps:g} m/s")
        if airspeed < spec.airspeed_min_mps - tol:
            parts.append(f"airspeed {airspeed:.2f} m/s below min {spec.airspeed_min_mps:g} m/s")
        if abs(turn_rate) > spec.turn_rate_max_radps + tol:
            parts.append(f"|turn rate| {abs(turn_rate):.4f} rad/s above max {spec.turn_rate_max_radps:g} rad/s")
        return "; ".join(parts)

    def update_states(
        self,
        spec: MissionSpec,
        got: list[UavState | None],
        airspeed: F64,
        turn: F64,
        degraded: NDArray[np.bool_],
        present: NDArray[np.bool_],
        t_s: float,
        out: list[Event],
        *,
        mission_id: str | None = None,
    ) -> None:
        """Constraint and degraded alerts (CONTROL_SPEC §2 limits of ``spec``; the agent's ``degraded`` flag)."""
        tol = self.constraint_tolerance
        # limits bind a vehicle in flight: one parked at its start point until t0 (mode "assigned",
        # or "tracking" once started but before t0: airspeed and turn rate 0 at a negative mission
        # time of this mission, as uav_agent publishes it) or one that left the formation is not a violation
        flying = np.array(
            [st is not None and st.mode in _JUDGED_MODES and not parked(st, mission_id) for st in got], dtype=bool
        )
        with np.errstate(invalid="ignore"):
            violates = (
                present
                & flying
                & (
                    (airspeed > spec.airspeed_max_mps + tol)
                    | (airspeed < spec.airspeed_min_mps - tol)
                    | (np.abs(turn) > spec.turn_rate_max_radps + tol)
                )
            )
        ids = self.slot_ids
        watched = {k[1][0] for k in self._alerts if k[0] in ("constraint", "degraded")}
        candidates = set(np.flatnonzero(violates | degraded).tolist()) | {self._index[u] for u in watched}
        for s in sorted(candidates):
            if got[s] is None:
                continue
            uid = ids[s]
            a, w = float(airspeed[s]), float(turn[s])
            self._observe(
                ("constraint", (uid,)),
                bool(violates[s]),
                t_s,
                self._constraint_detail(spec, a, w) if violates[s] else "",
                {"airspeed_mps": a, "turn_rate_radps": w},
                out,
            )
            self._observe(
                ("degraded", (uid,)),
                bool(degraded[s]),
                t_s,
                "the agent lacks some input (e.g. a neighbour's state)",
                {},
                out,
            )

    def update_links(self, link_of: list[LinkState | None], t_s: float, out: list[Event]) -> None:
        """Link alerts for formation UAVs whose link is stale or lost (server.fleet.registry)."""
        for uid, link in zip(self.slot_ids, link_of, strict=True):
            key: _AlertKey = ("link", (uid,))
            if link is None or (link == "active" and key not in self._alerts):
                continue
            before = self._alerts.get(key)
            self._observe(key, link != "active", t_s, f"link {link}", {"link": link}, out)
            after = self._alerts.get(key)
            if before is not None and after is not None and after["link"] != before["link"]:
                out.append(("alert.updated", {**after, "uav_ids": [uid], "t_s": t_s}))

    def update_implausible(
        self, quarantined: Mapping[str, tuple[bool, int, str]], t_s: float, out: list[Event]
    ) -> None:
        """``implausible_state`` alerts: ``quarantined`` is, per formation UAV, whether it is implausible
        now (a state quarantined within the fleet registry's hold time), its count of quarantined
        states and the kind of the last one."""
        for uid in self.slot_ids:
            entry = quarantined.get(uid)
            if entry is None:
                continue
            bad, count, kind = entry
            key: _AlertKey = ("implausible_state", (uid,))
            if bad or key in self._alerts:
                detail = f"{count} state(s) quarantined, last for {kind}"
                self._observe(key, bad, t_s, detail, {"quarantine_kind": kind, "quarantined": count}, out)
