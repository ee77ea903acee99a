"""Unicycle kinematics with wind and the constant-velocity target track (CONTROL_SPEC §2).

Inertial ENU metres, heading rad from +x CCW, airspeed m/s, turn rate rad/s, wind m/s.
:func:`track_position` is the one place that moves a point along a constant-velocity track:
the target ``p_T(t) = p_T(0) + V_T t`` of every law, monitor and recorder, and the
prediction of a neighbour from its last sample.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Coord", "airspeed_command", "track_position", "unicycle_hold_step", "unicycle_rates"]

F64 = NDArray[np.float64]
Coord: TypeAlias = float | F64
"""A coordinate or time: a Python float, or an array (per vehicle, per sample) that broadcasts."""
_STRAIGHT_RADPS = 1e-9


def track_position(
    t_s: Coord, *, position_m: tuple[Coord, Coord], velocity_mps: tuple[Coord, Coord], t0_s: Coord = 0.0
) -> tuple[Coord, Coord]:
    """Position (ENU m) at mission time ``t_s`` of a point at ``position_m`` at ``t0_s``, moving at
    the constant ``velocity_mps`` (m/s): ``p(t) = p(t0) + V (t - t0)`` (CONTROL_SPEC §2).

    With the defaults this is the target track ``p_T(t) = p_T(0) + V_T t`` of a spec. Plain
    arithmetic, so floats stay floats (the per-UAV path) and arrays of any shape broadcast.
    """
    dt = t_s - t0_s
    return position_m[0] + velocity_mps[0] * dt, position_m[1] + velocity_mps[1] * dt


def airspeed_command(
    demand_mps: ArrayLike, *, airspeed_min_mps: ArrayLike, airspeed_max_mps: ArrayLike
) -> tuple[F64, NDArray[np.bool_]]:
    """u1 = clip(demand, vmin, vmax) (m/s, S-2; §7 step 4: a safety net) and where the clip acted.

    The limits are floats or arrays broadcasting against the demand (one pair per UAV).
    """
    v = np.asarray(demand_mps, dtype=np.float64)
    u1: F64 = np.clip(v, airspeed_min_mps, airspeed_max_mps)
    return u1, u1 != v


def unicycle_rates(
    heading_rad: ArrayLike, airspeed_mps: ArrayLike, turn_rate_radps: ArrayLike, *, wind_mps: tuple[float, float]
) -> tuple[F64, F64, F64]:
    """(Xdot, Ydot, psidot) = (u1 cos psi + W_x, u1 sin psi + W_y, u2) (§2)."""
    psi = np.asarray(heading_rad, dtype=np.float64)
    u1 = np.asarray(airspeed_mps, dtype=np.float64)
    return u1 * np.cos(psi) + wind_mps[0], u1 * np.sin(psi) + wind_mps[1], np.asarray(turn_rate_radps, dtype=np.float64)


def unicycle_hold_step(
    x_m: ArrayLike,
    y_m: ArrayLike,
    heading_rad: ArrayLike,
    airspeed_mps: ArrayLike,
    turn_rate_radps: ArrayLike,
    dt_s: float,
    *,
    wind_mps: tuple[float, float],
) -> tuple[F64, F64, F64]:
    """Exact solution over dt_s with (u1, u2) held constant: a circular arc plus wind drift (§2).

    ``psi' = psi + u2 dt``; ``x' = x + u1 (sin psi' - sin psi)/u2 + W_x dt``;
    ``y' = y - u1 (cos psi' - cos psi)/u2 + W_y dt`` (straight line when |u2| is ~0).
    """
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    psi = np.asarray(heading_rad, dtype=np.float64)
    u1 = np.asarray(airspeed_mps, dtype=np.float64)
    u2 = np.asarray(turn_rate_radps, dtype=np.float64)
    psi1 = psi + u2 * dt_s
    straight = np.abs(u2) < _STRAIGHT_RADPS
    safe = np.where(straight, 1.0, u2)
    # sin(a) - sin(b) = 2 cos((a+b)/2) sin((a-b)/2): no cancellation for small turns
    half = 0.5 * u2 * dt_s
    mid = psi + half
    chord = np.where(straight, u1 * dt_s, 2.0 * u1 * np.sin(half) / safe)
    return x + chord * np.cos(mid) + wind_mps[0] * dt_s, y + chord * np.sin(mid) + wind_mps[1] * dt_s, psi1
