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

Alerts (separation, constraint, link, degraded, implausible_state) and their hysteresis are kept by
:class:`server.live.alerts.AlertBook`; the minimum separation and the close pairs come from
:func:`sim_core.metrics.close_pairs` (exact and sub-quadratic: a uniform grid, never the n^2 matrix).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.messages import UavState
from protocol.mission import MissionSpec
from server.fleet.registry import LinkState
from server.live.alerts import ALERT_KINDS, HOLD_EPS_S, AlertBook, AlertKind, Event
from sim_core.angles import TWO_PI
from sim_core.formation import SlotPlan
from sim_core.kinematics import track_position
from sim_core.metrics import spacing_errors
from sim_core.spacing import chain_errors

__all__ = ["ALERT_KINDS", "AlertKind", "Event", "MissionMonitor", "MonitorUpdate"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class MonitorUpdate:
    """What one :meth:`MissionMonitor.update` produced: JSON-ready metrics and the events to emit."""

    metrics: dict[str, Any]
    events: list[Event]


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
        self._alerts = AlertBook(
            separation_horizontal_m=separation_horizontal_m,
            separation_vertical_m=separation_vertical_m,
            constraint_tolerance=constraint_tolerance,
            clear_after_s=clear_after_s,
        )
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
        self._alerts.set_formation(ids)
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
        self._alerts.drop_departed(links, t, self._pending)

    # --- update -------------------------------------------------------------------------------

    def update(
        self,
        states: Mapping[str, UavState],
        links: Mapping[str, LinkState],
        t_s: float,
        quarantined: Mapping[str, tuple[bool, int, str]] | None = None,
    ) -> MonitorUpdate:
        """Metrics and events for the latest ``states`` (by UAV id) and ``links`` at mission time ``t_s``.

        Entries for UAVs outside the formation are ignored; formation UAVs may be missing.
        ``quarantined``: per UAV, whether it is implausible now, its count of quarantined states and
        the last kind (the
        ``implausible_state`` alerts, :meth:`~server.live.alerts.AlertBook.update_implausible`).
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
        vx, vy = spec.target.velocity_mps
        tx, ty = track_position(t_track, position_m=spec.target.position_m, velocity_mps=(vx, vy))
        dx, dy = x - tx, y - ty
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
            converged = t_s - self._hold_start >= self.hold_s - HOLD_EPS_S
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

        min_sep = self._alerts.update_separation(x, y, z, present, t_s, events)
        self._alerts.update_states(
            spec, got, airspeed, turn, degraded, present, t_s, events, mission_id=self.mission_id
        )
        self._alerts.update_links(link_of, t_s, events)
        if quarantined is not None:
            self._alerts.update_implausible(quarantined, t_s, events)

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
            "alerts": self._alerts.raised(),
        }
        return MonitorUpdate(metrics=metrics, events=events)

    def _spacing_errors(self, theta: F64) -> F64:
        """Spacing errors (rad) in slot order: chain (n-1), ring (n) (CONTROL_SPEC §9.1, §9.2)."""
        if theta.shape[0] < 2:
            return np.zeros(0)
        if self._natural_spacing:
            return spacing_errors(theta, architecture=self.spec.architecture)
        return chain_errors(theta, spacing_rad=self._theta_d)  # a chain with its own theta_d
