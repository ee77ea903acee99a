"""Lyapunov guidance vector field, phi, desired heading and its rate (CONTROL_SPEC §3–§4).

All positions are *relative* to the target in the local ENU frame (x east, y north, m);
circulation is counter-clockwise. Every function is elementwise over any batch shape.
The field direction is undefined at r = 0; callers guard with ``r >= MIN_RANGE_M``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MIN_RANGE_M",
    "desired_heading",
    "desired_heading_rate",
    "desired_heading_rate_along_field",
    "desired_heading_rate_with_error",
    "guidance_polar",
    "guidance_velocity",
    "phi_angle",
]

F64 = NDArray[np.float64]
MIN_RANGE_M = 1.0
"""Range below which the field is not evaluated (CONTROL_SPEC §3 guard)."""


def _range(x_m: ArrayLike, y_m: ArrayLike) -> tuple[F64, F64, F64]:
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    return x, y, np.maximum(np.hypot(x, y), MIN_RANGE_M)


def guidance_velocity(
    x_m: ArrayLike, y_m: ArrayLike, *, radius_m: float | ArrayLike, speed_mps: float | ArrayLike
) -> tuple[F64, F64]:
    """Desired relative velocity f(x, y) (m/s), Cartesian form, CONTROL_SPEC §3 (S-5).

    ``|f| = speed_mps`` everywhere; the circle ``r = radius_m`` is the CCW limit cycle.
    """
    x, y, r = _range(x_m, y_m)
    rd = np.asarray(radius_m, dtype=np.float64)
    a = r * r - rd * rd
    b = 2.0 * r * rd
    scale = -np.asarray(speed_mps, dtype=np.float64) / (r * (r * r + rd * rd))
    return scale * (x * a + y * b), scale * (y * a - x * b)


def guidance_polar(r_m: ArrayLike, *, radius_m: float | ArrayLike, speed_mps: float | ArrayLike) -> tuple[F64, F64]:
    """Polar form of the field (CONTROL_SPEC §3, S-6): returns (rdot m/s, r*thetadot m/s)."""
    r = np.asarray(r_m, dtype=np.float64)
    rd = np.asarray(radius_m, dtype=np.float64)
    v = np.asarray(speed_mps, dtype=np.float64)
    den = r * r + rd * rd
    return -v * (r * r - rd * rd) / den, v * (2.0 * r * rd) / den


def phi_angle(r_m: ArrayLike, *, radius_m: float | ArrayLike) -> F64:
    """phi = 2 atan2(rd, r) in (0, pi) (CONTROL_SPEC §3, S-13); pi/2 on the circle."""
    return 2.0 * np.arctan2(np.asarray(radius_m, dtype=np.float64), np.asarray(r_m, dtype=np.float64))


def desired_heading(x_m: ArrayLike, y_m: ArrayLike, *, radius_m: float | ArrayLike) -> F64:
    """psi_d = atan2(f_y, f_x) = wrap(theta - phi + pi) (rad, CONTROL_SPEC §4, S-11/S-15 fixed)."""
    fx, fy = guidance_velocity(x_m, y_m, radius_m=radius_m, speed_mps=1.0)
    return np.arctan2(fy, fx)


def desired_heading_rate(
    x_m: ArrayLike,
    y_m: ArrayLike,
    vx_mps: ArrayLike,
    vy_mps: ArrayLike,
    *,
    radius_m: float | ArrayLike,
) -> F64:
    """Exact general psi_d_dot (rad/s) for any relative motion (CONTROL_SPEC §4).

    ``psi_d_dot = thetadot + 2 rd rdot / (r^2 + rd^2)`` with the *actual* relative velocity
    ``(vx_mps, vy_mps)`` of the UAV w.r.t. the target (inertial velocity minus target velocity).
    """
    x, y, r = _range(x_m, y_m)
    vx = np.asarray(vx_mps, dtype=np.float64)
    vy = np.asarray(vy_mps, dtype=np.float64)
    rd = np.asarray(radius_m, dtype=np.float64)
    r2 = r * r
    rdot = (x * vx + y * vy) / r
    thetadot = (x * vy - y * vx) / r2
    return thetadot + 2.0 * rd * rdot / (r2 + rd * rd)


def desired_heading_rate_along_field(
    r_m: ArrayLike, *, radius_m: float | ArrayLike, airspeed_mps: float | ArrayLike
) -> F64:
    """psi_d_dot = 4 u1 rd^3 / (r^2 + rd^2)^2 when flying along the field (§4, S-12)."""
    r = np.asarray(r_m, dtype=np.float64)
    rd = np.asarray(radius_m, dtype=np.float64)
    return 4.0 * np.asarray(airspeed_mps, dtype=np.float64) * rd**3 / (r * r + rd * rd) ** 2


def desired_heading_rate_with_error(
    r_m: ArrayLike,
    heading_error_rad: ArrayLike,
    *,
    radius_m: float | ArrayLike,
    airspeed_mps: float | ArrayLike,
) -> F64:
    """psi_d_dot with heading error psi_e (stationary target, no wind), §4 (corrects S-19).

    ``(u1/r) [sin(phi - psi_e) - sin(phi) cos(phi - psi_e)]``.
    """
    r = np.asarray(r_m, dtype=np.float64)
    pe = np.asarray(heading_error_rad, dtype=np.float64)
    ph = phi_angle(r, radius_m=radius_m)
    u1 = np.asarray(airspeed_mps, dtype=np.float64)
    rate: F64 = (u1 / r) * (np.sin(ph - pe) - np.sin(ph) * np.cos(ph - pe))
    return rate
