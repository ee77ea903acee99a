"""Analytic solution of the ideal guidance field (CONTROL_SPEC §5; corrects S-8..S-10).

``Dth`` is the cumulative (unwrapped) bearing change since the start, >= 0.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "contraction_factor",
    "radius_after_sweep",
    "sweep_at_time",
    "time_after_sweep",
    "time_to_radius_band",
]

F64 = NDArray[np.float64]


def contraction_factor(r0_m: float, *, radius_m: float) -> float:
    """k = (r0 - rd)/(r0 + rd) in (-1, 1) (§5)."""
    if not (r0_m > 0 and radius_m > 0):
        raise ValueError(f"need r0_m > 0 and radius_m > 0, got {r0_m}, {radius_m}")
    return (r0_m - radius_m) / (r0_m + radius_m)


def radius_after_sweep(dtheta_rad: ArrayLike, *, r0_m: float, radius_m: float) -> F64:
    """r(Dth) = rd (1 + k e^{-Dth})/(1 - k e^{-Dth}) (m), §5 (E5)."""
    k = contraction_factor(r0_m, radius_m=radius_m)
    u = k * np.exp(-np.asarray(dtheta_rad, dtype=np.float64))
    return radius_m * (1.0 + u) / (1.0 - u)


def time_after_sweep(dtheta_rad: ArrayLike, *, r0_m: float, radius_m: float, speed_mps: float) -> F64:
    """t(Dth) = (rd/v) [Dth + 2k(1 - e^{-Dth}) / ((1-k)(1 - k e^{-Dth}))] (s), §5 (E6)."""
    k = contraction_factor(r0_m, radius_m=radius_m)
    d = np.asarray(dtheta_rad, dtype=np.float64)
    e = np.exp(-d)
    return (radius_m / speed_mps) * (d + 2.0 * k * (1.0 - e) / ((1.0 - k) * (1.0 - k * e)))


def sweep_at_time(t_s: ArrayLike, *, r0_m: float, radius_m: float, speed_mps: float, tol_rad: float = 1e-14) -> F64:
    """Dth(t): invert t(Dth) by Newton from Dth = v t / rd (§5); derivative (r^2+rd^2)/(2 v rd)."""
    t = np.asarray(t_s, dtype=np.float64)
    d = speed_mps * t / radius_m
    for _ in range(60):
        r = radius_after_sweep(d, r0_m=r0_m, radius_m=radius_m)
        res = time_after_sweep(d, r0_m=r0_m, radius_m=radius_m, speed_mps=speed_mps) - t
        step = res / ((r * r + radius_m * radius_m) / (2.0 * speed_mps * radius_m))
        d = d - step
        if float(np.max(np.abs(step), initial=0.0)) < tol_rad:
            break
    return d


def time_to_radius_band(eps_m: float, *, r0_m: float, radius_m: float, speed_mps: float) -> float:
    """First time (s) at which |r - rd| <= eps_m along the ideal field (§5); 0 if already inside."""
    if eps_m <= 0:
        raise ValueError(f"eps_m must be > 0, got {eps_m}")
    if abs(r0_m - radius_m) <= eps_m:
        return 0.0
    k = contraction_factor(r0_m, radius_m=radius_m)
    q = eps_m / (2.0 * radius_m + eps_m) if r0_m > radius_m else eps_m / (2.0 * radius_m - eps_m)
    dth = math.log(abs(k) / q)
    return float(time_after_sweep(dth, r0_m=r0_m, radius_m=radius_m, speed_mps=speed_mps))
