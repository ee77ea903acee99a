"""Live mission metrics, convergence detection and alerts from telemetry (DESIGN §1 "metrics, alerts", §8).

Pure logic, no I/O: the owner of a running mission feeds :meth:`MissionMonitor.update` with the
latest :class:`~protocol.messages.UavState` of each UAV of the formation and the link states of
:class:`~server.fleet.registry.FleetRegistry` (about 10 times per second), publishes the returned events and
fans the metrics out. :meth:`MissionMonitor.replan` follows the formation manager's re-plans.

Frames and units (STYLE): local ENU metres of the mission (x east, y north, z up), bearings in
radians from +x counter-clockwise seen from the target, mission time ``t_s`` in seconds (DESIGN §7).

Metrics (JSON-ready: finite numbers, ``None`` where unknown; per-UAV dicts in slot order):

* radius error ``r_i - rd`` (m, CONTROL_SPEC §3, §12): ``r_i`` is the state's own ``range_m`` for a
  state of this mission, else the distance of its position from the spec's target track
  ``p_T(t) = position_m + velocity_mps * t`` (§2) at the state's time when it is of this mission,
  otherwise at the update's ``t_s`` (another mission's clock means nothing here);
* spacing error (deg): the architecture's own error signal as :func:`sim_core.metrics.spacing_errors`
  defines it, in slot order (CONTROL_SPEC §9.1, §9.2, §11.2). Chain: follower slot i has
  ``wrap(theta_{i+1} - theta_i - theta_d)``, the leader (last slot) has none (``None``). Ring: slot i
  has the error of the gap ahead of it, ``wrap(g_i - 2 pi/n)``, ``g_i = theta_{i+1} - theta_i``
  (the closing gap ``theta_1 + 2 pi - theta_n`` for the last slot). Unknown when the UAV's or the
  neighbour's bearing is;
* horizontal minimum separation over all pairs (m), airspeed per UAV (m/s), link per UAV
  (``active`` / ``stale`` / ``lost`` of :mod:`server.fleet.registry`, ``None`` when unknown).

Convergence: every formation UAV reporting (a state, and a link not stale or lost when the link is
known), ``|radius error| < radius_tolerance_m`` and every spacing error ``< spacing_tolerance_deg``
(the strict tolerances of :mod:`sim_core.metrics`, 1 m / 1 deg) without a break for ``hold_s`` mission
seconds. Then one ``mission.converged`` event whose ``t_s`` is the time the condition started to hold;
once per formation (re-armed by :meth:`MissionMonitor.replan`). A later break only shows as
``converged: False`` in the metrics.

Alerts, one per (kind, set of UAVs), raised and cleared with hysteresis so a 10 Hz feed does not spam:

* ``separation`` — a pair with horizontal distance < H and vertical distance < V (UAVs on separate
  altitude layers do not alert, CONTROL_SPEC §11.12); cleared only when horizontal > 1.1 H or
  vertical > 1.1 V;
* ``constraint`` — airspeed outside ``[airspeed_min_mps, airspeed_max_mps]`` or
  ``|turn_rate_radps| > turn_rate_max_radps`` (CONTROL_SPEC §2, S-2/S-3) by more than
  ``constraint_tolerance`` (m/s, rad/s), for a vehicle in flight: not one parked at its start
  point before t0 (mode ``assigned``, or ``tracking`` with airspeed and turn rate 0 at ``t_s < 0``);
* ``link`` — the UAV's link is ``stale`` or ``lost`` (server.fleet.registry);
* ``degraded`` — the state says ``degraded``: the agent lacks some input, e.g. a neighbour's state.

``constraint``, ``link`` and ``degraded`` clear once their condition has been observed absent for
``clear_after_s`` mission seconds. An alert whose UAV sends nothing (no state; no link entry) keeps
its status: nothing is observed, nothing changes. While an alert stays raised its ``detail`` may be
updated without an event (a constraint's numbers), except a link alert whose link changes (stale ->
lost, lost -> stale): that is an ``alert.updated`` event, so a lost link is announced as such.

The separation search is vectorised: UAVs are sorted along the axis of larger extent and compared
with the k-th next UAV for growing blocks of k until the gap along that axis exceeds both the
alert distance and the best distance found (exact; no Python loop over pairs).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal, TypeAlias

import numpy as np
from numpy.typing import NDArray

from protocol.messages import UavState
from server.fleet.registry import LinkState
from sim_core.angles import TWO_PI
from sim_core.formation import SlotPlan
from sim_core.metrics import spacing_errors
from sim_core.mission import MissionSpec
from sim_core.spacing import chain_errors

__all__ = [
    "ALERT_KINDS",
    "AlertKind",
    "Event",
    "MissionMonitor",
    "MonitorUpdate",
    "close_pairs",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

AlertKind: TypeAlias = Literal["separation", "constraint", "link", "degraded"]
ALERT_KINDS: Final[tuple[AlertKind, ...]] = ("separation", "constraint", "link", "degraded")
Event: TypeAlias = tuple[str, dict[str, Any]]
"""(event type, JSON-ready detail), e.g. ``("alert.raised", {...})``."""

SEPARATION_CLEAR_FACTOR: Final = 1.1
"""A separation alert clears only beyond 1.1 H horizontally or 1.1 V vertically."""
_HOLD_EPS_S: Final = 1e-9
_BLOCK_MIN: Final = 8
_BLOCK_MAX: Final = 256

_AlertKey: TypeAlias = tuple[str, tuple[str, ...]]


@dataclass(frozen=True)
class MonitorUpdate:
    """What one :meth:`MissionMonitor.update` produced: JSON-ready metrics and the events to emit."""

    metrics: dict[str, Any]
    events: list[Event]


def close_pairs(x_m: F64, y_m: F64, z_m: F64, *, horizontal_m: float, vertical_m: float) -> tuple[float, I64, I64]:
    """Minimum horizontal separation and the close pairs of a set of UAVs (ENU m, shape (n,)).

    Returns ``(min_sep_m, i, j)``: the minimum horizontal distance over all pairs (``inf`` for
    n < 2) and the index pairs ``i < j`` with horizontal distance < ``horizontal_m`` and
    ``|z_i - z_j| < vertical_m``. Exact; cost about n times the number of UAVs within
    ``max(horizontal_m, min_sep_m)`` along the sort axis.
    """
    n = int(x_m.shape[0])
    empty = np.zeros(0, dtype=np.int64)
    if n < 2:
        return math.inf, empty, empty
    a, b = (x_m, y_m) if np.ptp(x_m) >= np.ptp(y_m) else (y_m, x_m)
    order = np.argsort(a, kind="stable").astype(np.int64)
    a_s, b_s, z_s = a[order], b[order], z_m[order]
    # padding past the end: infinitely far along the sort axis and vertically, so never close
    a_p = np.concatenate([a_s, np.full(n, np.inf)])
    b_p = np.concatenate([b_s, np.zeros(n)])
    z_p = np.concatenate([z_s, np.full(n, np.inf)])
    h2 = horizontal_m * horizontal_m
    best2 = math.inf
    found_i: list[I64] = []
    found_j: list[I64] = []
    k0, block = 1, _BLOCK_MIN
    while k0 < n:
        k1 = min(k0 + block, n)
        m = n - k0  # rows that have a partner at offset k0
        rows = np.arange(m)[:, None]
        cols = rows + np.arange(k0, k1)[None, :]
        da = a_p[cols] - a_s[:m, None]
        db = b_p[cols] - b_s[:m, None]
        d2 = da * da + db * db
        best2 = min(best2, float(d2.min()))
        close = (d2 < h2) & (np.abs(z_p[cols] - z_s[:m, None]) < vertical_m)
        if close.any():
            r, c = np.nonzero(close)
            found_i.append(order[r])
            found_j.append(order[cols[r, c]])
        # sorted: a_s[i + k] - a_s[i] grows with k, so no later offset can be closer than this gap
        gap = float(da[:, -1].min())
        if gap >= max(horizontal_m, math.sqrt(best2)):
            break
        k0, block = k1, min(2 * block, _BLOCK_MAX)
    if not found_i:
        return math.sqrt(best2), empty, empty
    i, j = np.concatenate(found_i), np.concatenate(found_j)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    return math.sqrt(best2), lo, hi


_JUDGED_MODES: Final = ("tracking", "hold")
"""Modes whose airspeed and turn rate are checked against the spec's limits."""


def _aligned(
    r: F64, theta: F64, dx: F64, dy: F64, vrx: F64, vry: F64, st_t: F64, own: NDArray[np.bool_]
) -> tuple[F64, F64]:
    """Range and bearing of this mission's states moved to their newest common time.

    The UAVs' latest states are up to one publish period apart (0.1 mission s at 10 Hz: 0.4 deg
    of bearing at 20 m/s on 300 m), which is a large part of the 1 deg spacing tolerance; each
    is advanced to the newest state time with its own range rate and angular rate about the
    target, ``(dx vry - dy vrx) / r^2`` (velocities relative to the target, CONTROL_SPEC §2)."""
    use = own & np.isfinite(st_t)
    if not use.any():
        return r, theta
    dt = np.where(use, np.nanmax(np.where(use, st_t, np.nan)) - st_t, 0.0)
    r2 = dx * dx + dy * dy
    with np.errstate(invalid="ignore", divide="ignore"):
        omega = np.where(r2 > 1e-12, (dx * vry - dy * vrx) / r2, 0.0)
        r_dot = np.where(r2 > 1e-12, (dx * vrx + dy * vry) / np.sqrt(r2), 0.0)
    return r + np.nan_to_num(r_dot) * dt, theta + np.nan_to_num(omega) * dt


def _nan_to_none(values: F64) -> list[float | None]:
    return [None if v != v else v for v in values.tolist()]


def _max_abs(values: F64) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.abs(finite).max()) if finite.size else None


class MissionMonitor:
    """Live metrics, convergence and alerts of one mission's formation (see the module docstring).

    ``slot_ids`` and ``plans`` are the formation in slot order (:func:`sim_core.formation.plan_formation`);
    ``mission_id`` names the mission whose states carry trustworthy ``range_m``/``bearing_rad``
    (``None``: always computed from the spec's target track). Distances in m, speeds in m/s,
    times in mission seconds. Not thread-safe: one owner calls it.
    """

    def __init__(
        self,
        spec: MissionSpec,
        slot_ids: Sequence[str],
        plans: Sequence[SlotPlan],
        *,
        mission_id: str | None = None,
        separation_horizontal_m: float = 50.0,
        separation_vertical_m: float = 30.0,
        radius_tolerance_m: float = 1.0,
        spacing_tolerance_deg: float = 1.0,
        hold_s: float = 10.0,
        constraint_tolerance: float = 1e-6,
        clear_after_s: float = 2.0,
    ) -> None:
        for name, value in (
            ("separation_horizontal_m", separation_horizontal_m),
            ("separation_vertical_m", separation_vertical_m),
            ("radius_tolerance_m", radius_tolerance_m),
            ("spacing_tolerance_deg", spacing_tolerance_deg),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name, value in (
            ("hold_s", hold_s),
            ("constraint_tolerance", constraint_tolerance),
            ("clear_after_s", clear_after_s),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        self.mission_id = mission_id
        self.separation_horizontal_m = separation_horizontal_m
        self.separation_vertical_m = separation_vertical_m
        self.radius_tolerance_m = radius_tolerance_m
        self.spacing_tolerance_deg = spacing_tolerance_deg
        self.hold_s = hold_s
        self.constraint_tolerance = constraint_tolerance
        self.clear_after_s = clear_after_s
        self._alerts: dict[_AlertKey, dict[str, Any]] = {}
        self._last_bad_t: dict[_AlertKey, float] = {}
        self._pending: list[Event] = []
        self._last_t_s: float | None = None
        self._set_formation(spec, slot_ids, plans)

    # --- formation ---------------------------------------------------------------------------

    def _set_formation(self, spec: MissionSpec, slot_ids: Sequence[str], plans: Sequence[SlotPlan]) -> None:
        ids = list(slot_ids)
        n = len(ids)
        if len(set(ids)) != n:
            raise ValueError("slot ids must be unique")
        if len(plans) != n:
            raise ValueError(f"{len(plans)} plans for {n} slots")
        for s, (uid, p) in enumerate(zip(ids, plans, strict=True)):
            if p.uav_id != uid or p.slot != s:
                raise ValueError(f"plan {s} is for {p.uav_id!r} slot {p.slot}, expected {uid!r} slot {s}")
        spacing = {p.spacing_rad for p in plans}
        if len(spacing) > 1:
            raise ValueError("plans disagree on theta_d")
        theta_d = spacing.pop() if spacing else TWO_PI
        natural = n == 0 or math.isclose(theta_d, TWO_PI / n, rel_tol=1e-12, abs_tol=1e-12)
        if spec.architecture == "ring" and not natural:
            raise ValueError("a ring's gaps sum to 2 pi: theta_d must be 2 pi / n (CONTROL_SPEC §9.2)")
        self.spec = spec
        self.slot_ids: list[str] = ids
        self.plans: list[SlotPlan] = list(plans)
        self._theta_d = theta_d
        self._natural_spacing = natural
        self._index = {u: s for s, u in enumerate(ids)}
        self._hold_start: float | None = None
        self._converged_at: float | None = None

    def replan(
        self,
        spec: MissionSpec,
        slot_ids: Sequence[str],
        plans: Sequence[SlotPlan],
        *,
        links: Mapping[str, LinkState] | None = None,
    ) -> None:
        """The formation changed (a UAV lost or joined): re-arm convergence, drop others' alerts.

        Alerts naming a UAV no longer in the formation are cleared; their ``alert.cleared``
        events come with the next :meth:`update`. ``links``: the link states at the re-plan; a
        UAV that leaves because its link is lost gets its link alert updated to ``lost`` first
        (an ``alert.updated`` event), so the loss is announced even though the re-plan came
        before the next :meth:`update` could see it.
        """
        self._set_formation(spec, slot_ids, plans)
        t = self._last_t_s if self._last_t_s is not None else 0.0
        for key in [k for k in self._alerts if any(u not in self._index for u in k[1])]:
            alert = self._alerts[key]
            if key[0] == "link" and links is not None and links.get(key[1][0]) == "lost" and alert["link"] != "lost":
                alert.update(detail="link lost", link="lost")
                self._pending.append(("alert.updated", {**alert, "uav_ids": list(key[1]), "t_s": t}))
            self._clear(key, t, "left the formation", self._pending)

    # --- alerts -------------------------------------------------------------------------------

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
        elif alert is not None and t_s - self._last_bad_t.get(key, t_s) >= self.clear_after_s - _HOLD_EPS_S:
            self._clear(key, t_s, f"{key[0]} condition absent for {self.clear_after_s:g} s", out)

    def _constraint_detail(self, airspeed: float, turn_rate: float) -> str:
        spec, tol = self.spec, self.constraint_tolerance
        parts = []
        if airspeed > spec.airspeed_max_mps + tol:
            parts.append(f"airspeed {airspeed:.2f} m/s above max {spec.airspeed_max_mps:g} m/s")
        if airspeed < spec.airspeed_min_mps - tol:
            parts.append(f"airspeed {airspeed:.2f} m/s below min {spec.airspeed_min_mps:g} m/s")
        if abs(turn_rate) > spec.turn_rate_max_radps + tol:
            parts.append(f"|turn rate| {abs(turn_rate):.4f} rad/s above max {spec.turn_rate_max_radps:g} rad/s")
        return "; ".join(parts)

    # --- update -------------------------------------------------------------------------------

    def update(self, states: Mapping[str, UavState], links: Mapping[str, LinkState], t_s: float) -> MonitorUpdate:
        """Metrics and events for the latest ``states`` (by UAV id) and ``links`` at mission time ``t_s``.

        Entries for UAVs outside the formation are ignored; formation UAVs may be missing.
        """
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        events: list[Event] = self._pending
        self._pending = []
        self._last_t_s = t_s
        ids, n, spec = self.slot_ids, len(self.slot_ids), self.spec
        got = [states.get(u) for u in ids]
        present = np.array([st is not None for st in got], dtype=bool)
        nan = math.nan
        rows = [
            (
                st.x_m,
                st.y_m,
                st.z_m,
                st.airspeed_mps,
                st.turn_rate_radps,
                st.t_s,
                nan if st.range_m is None else st.range_m,
                nan if st.bearing_rad is None else st.bearing_rad,
                1.0 if (self.mission_id is not None and st.mission_id == self.mission_id) else 0.0,
                1.0 if st.degraded else 0.0,
                st.vx_mps,
                st.vy_mps,
            )
            if st is not None
            else (nan,) * 12
            for st in got
        ]
        data = np.array(rows, dtype=np.float64).reshape(n, 12)
        x, y, z, airspeed, turn, st_t, rng_m, brg = (data[:, k] for k in range(8))
        own = data[:, 8] == 1.0
        degraded = data[:, 9] == 1.0
        # target track at the state's time (this mission's clock) or at t_s (CONTROL_SPEC §2)
        t_track = np.where(own, st_t, t_s)
        (px, py), (vx, vy) = spec.target.position_m, spec.target.velocity_mps
        dx, dy = x - (px + vx * t_track), y - (py + vy * t_track)
        r_calc = np.hypot(dx, dy)
        with np.errstate(invalid="ignore"):
            b_calc = np.where(r_calc > 1e-9, np.arctan2(dy, dx), nan)
        r = np.where(own & np.isfinite(rng_m), rng_m, r_calc)
        theta = np.where(own & np.isfinite(brg), brg, b_calc)
        r, theta = _aligned(r, theta, dx, dy, data[:, 10] - vx, data[:, 11] - vy, st_t, own)
        radius_err = r - spec.standoff_radius_m
        spacing_err_deg = np.degrees(self._spacing_errors(theta))

        per_uav_spacing = np.full(n, nan)
        per_uav_spacing[: spacing_err_deg.shape[0]] = spacing_err_deg  # chain leader / n = 1: none

        link_of = [links.get(u) for u in ids]
        reporting = present & np.array([lk is None or lk == "active" for lk in link_of], dtype=bool)
        ok = (
            n > 0
            and bool(reporting.all())
            and bool(np.all(np.abs(radius_err) < self.radius_tolerance_m))
            and bool(np.all(np.abs(spacing_err_deg) < self.spacing_tolerance_deg))
        )
        converged = False
        if not ok:
            self._hold_start = None
        else:
            if self._hold_start is None or t_s < self._hold_start:
                self._hold_start = t_s
            converged = t_s - self._hold_start >= self.hold_s - _HOLD_EPS_S
            if converged and self._converged_at is None:
                self._converged_at = self._hold_start
                events.append(
                    (
                        "mission.converged",
                        {
                            "t_s": self._hold_start,
                            "radius_error_max_m": _max_abs(radius_err),
                            "spacing_error_max_deg": _max_abs(spacing_err_deg),
                            "n_uavs": n,
                            "slot_ids": list(ids),
                        },
                    )
                )

        min_sep = self._update_separation(x, y, z, present, t_s, events)
        self._update_states(got, airspeed, turn, degraded, present, t_s, events)
        self._update_links(link_of, t_s, events)

        metrics: dict[str, Any] = {
            "t_s": t_s,
            "n_uavs": n,
            "n_present": int(present.sum()),
            "radius_error_m": dict(zip(ids, _nan_to_none(radius_err), strict=True)),
            "spacing_error_deg": dict(zip(ids, _nan_to_none(per_uav_spacing), strict=True)),
            "radius_error_max_m": _max_abs(radius_err),
            "spacing_error_max_deg": _max_abs(spacing_err_deg),
            "airspeed_mps": dict(zip(ids, _nan_to_none(airspeed), strict=True)),
            "link": dict(zip(ids, link_of, strict=True)),
            "min_separation_m": min_sep,
            "converged": converged,
            "converged_at_s": self._converged_at,
            "alerts": list(self._alerts.values()),
        }
        return MonitorUpdate(metrics=metrics, events=events)

    def _spacing_errors(self, theta: F64) -> F64:
        """Spacing errors (rad) in slot order: chain (n-1), ring (n) (CONTROL_SPEC §9.1, §9.2)."""
        if theta.shape[0] < 2:
            return np.zeros(0)
        if self._natural_spacing:
            return spacing_errors(theta, architecture=self.spec.architecture)
        return chain_errors(theta, spacing_rad=self._theta_d)  # a chain with its own theta_d

    def _update_separation(
        self, x: F64, y: F64, z: F64, present: NDArray[np.bool_], t_s: float, events: list[Event]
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
                    events,
                )
        for key in [k for k in self._alerts if k[0] == "separation" and k not in now]:
            sa, sb = self._index[key[1][0]], self._index[key[1][1]]
            if not (valid[sa] and valid[sb]):
                continue  # not observed: keep the alert
            h = math.hypot(x[sa] - x[sb], y[sa] - y[sb])
            v = abs(z[sa] - z[sb])
            if h > SEPARATION_CLEAR_FACTOR * H or v > SEPARATION_CLEAR_FACTOR * V:
                self._clear(key, t_s, f"separated: horizontal {h:.1f} m, vertical {v:.1f} m", events)
        return min_sep if math.isfinite(min_sep) else None

    def _update_states(
        self,
        got: list[UavState | None],
        airspeed: F64,
        turn: F64,
        degraded: NDArray[np.bool_],
        present: NDArray[np.bool_],
        t_s: float,
        events: list[Event],
    ) -> None:
        """Constraint and degraded alerts (CONTROL_SPEC §2 limits; the agent's ``degraded`` flag)."""
        spec, tol = self.spec, self.constraint_tolerance
        # limits bind a vehicle in flight: one parked at its start point until t0 (mode "assigned",
        # or "tracking" once started but before t0: airspeed and turn rate 0 at a negative mission
        # time of this mission, as uav_agent publishes it) or one that left the formation is not a violation
        flying = np.array([st is not None and st.mode in _JUDGED_MODES and not self._parked(st) for st in got])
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
                self._constraint_detail(a, w) if violates[s] else "",
                {"airspeed_mps": a, "turn_rate_radps": w},
                events,
            )
            self._observe(
                ("degraded", (uid,)),
                bool(degraded[s]),
                t_s,
                "the agent lacks some input (e.g. a neighbour's state)",
                {},
                events,
            )

    def _parked(self, st: UavState) -> bool:
        """A vehicle of this mission held at its start point before t0 (DESIGN §7: ``t_s < 0``)."""
        return (
            st.mission_id is not None
            and st.mission_id == self.mission_id
            and st.t_s < 0.0
            and st.airspeed_mps == 0.0
            and st.turn_rate_radps == 0.0
        )

    def _update_links(self, link_of: list[LinkState | None], t_s: float, events: list[Event]) -> None:
        """Link alerts for formation UAVs whose link is stale or lost (server.fleet.registry)."""
        for uid, link in zip(self.slot_ids, link_of, strict=True):
            key: _AlertKey = ("link", (uid,))
            if link is None or (link == "active" and key not in self._alerts):
                continue
            before = self._alerts.get(key)
            self._observe(key, link != "active", t_s, f"link {link}", {"link": link}, events)
            after = self._alerts.get(key)
            if before is not None and after is not None and after["link"] != before["link"]:
                events.append(("alert.updated", {**after, "uav_ids": [uid], "t_s": t_s}))
