"""Unicycle kinematics with wind (CONTROL_SPEC §2), for plants that hold commands between ticks.

Inertial ENU metres, heading rad from +x CCW, airspeed m/s, turn rate rad/s, wind m/s.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["unicycle_hold_step", "unicycle_rates"]

F64 = NDArray[np.float64]
_STRAIGHT_RADPS = 1e-9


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
