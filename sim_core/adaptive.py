"""Adaptive wind/target compensation (CONTROL_SPEC §7, corrected seed §III; §9.3 with spacing).

Per UAV, in the target-relative ENU frame. Estimator state: unconstrained ``ph = (phx, phy)``
(projection ``T_hat = T* tanh(ph)`` keeps each component inside the box, S-22 fixed), and the
reference model ``(r_p m, theta_p rad)`` (theta_p unwrapped). ``v`` is the nominal speed fed to
the field: v0, or the spacing-law speed v_i (§9.3). Elementwise over any batch shape.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_core.angles import wrap

__all__ = [
    "c_star",
    "commanded_air_velocity",
    "error_bounds",
    "estimate",
    "reference_model_rates",
    "update_law_rates",
]

F64 = NDArray[np.float64]


def estimate(phx: ArrayLike, phy: ArrayLike, *, bound_mps: float) -> tuple[F64, F64]:
    """T_hat = T* tanh(ph) (m/s), parameter projection of §7."""
    return bound_mps * np.tanh(np.asarray(phx, dtype=np.float64)), bound_mps * np.tanh(
        np.asarray(phy, dtype=np.float64)
    )


def commanded_air_velocity(
    x_m: ArrayLike,
    y_m: ArrayLike,
    rp_m: ArrayLike,
    thp_rad: ArrayLike,
    theta_rad: ArrayLike,
    tx_hat_mps: ArrayLike,
    ty_hat_mps: ArrayLike,
    *,
    radius_m: float,
    speed_mps: ArrayLike,
    kappa: float,
) -> tuple[F64, F64]:
    """N = f + T_hat + v_s e_t (m/s), corrected S-23; returns (N_x, N_y).

    ``v_s = -kappa v tanh(e_th) + beta``, ``beta = 2 v rd r (r + r_p) e_r / D``,
    ``D = (r^2 + rd^2)(r_p^2 + rd^2)``. ``theta_rad`` is the UAV's bearing (any representative;
    only ``wrap(theta - theta_p)`` and its sine/cosine are used).
    """
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    rp = np.asarray(rp_m, dtype=np.float64)
    v = np.asarray(speed_mps, dtype=np.float64)
    r2 = x * x + y * y
    r = np.sqrt(r2)
    rd2 = radius_m * radius_m
    den = r2 + rd2
    a, b = r2 - rd2, 2.0 * r * radius_m
    scale = -v / (r * den)
    fx, fy = scale * (x * a + y * b), scale * (y * a - x * b)
    e_r = r - rp
    e_th = wrap(np.asarray(theta_rad) - np.asarray(thp_rad))
    beta = 2.0 * v * radius_m * r * (r + rp) * e_r / (den * (rp * rp + rd2))
    vs = -kappa * v * np.tanh(e_th) + beta
    return fx + np.asarray(tx_hat_mps) - vs * y / r, fy + np.asarray(ty_hat_mps) + vs * x / r


def reference_model_rates(rp_m: ArrayLike, *, radius_m: float, speed_mps: ArrayLike) -> tuple[F64, F64]:
    """Reference model = ideal field (fixes the sign of S-27): (r_p_dot m/s, theta_p_dot rad/s)."""
    rp = np.asarray(rp_m, dtype=np.float64)
    v = np.asarray(speed_mps, dtype=np.float64)
    den = rp * rp + radius_m * radius_m
    return -v * (rp * rp - radius_m * radius_m) / den, 2.0 * v * radius_m / den


def update_law_rates(
    e_r_m: ArrayLike, e_th_rad: ArrayLike, theta_rad: ArrayLike, r_m: ArrayLike, *, gamma: float, mu_th_m2: float
) -> tuple[F64, F64]:
    """Update laws (S-33 corrected): (phx_dot, phy_dot) in 1/s.

    ``phx_dot = -gamma [e_r cos th - mu_th e_th sin th / r]``,
    ``phy_dot = -gamma [e_r sin th + mu_th e_th cos th / r]``.
    """
    er = np.asarray(e_r_m, dtype=np.float64)
    et = np.asarray(e_th_rad, dtype=np.float64)
    th = np.asarray(theta_rad, dtype=np.float64)
    r = np.asarray(r_m, dtype=np.float64)
    c, s = np.cos(th), np.sin(th)
    return -gamma * (er * c - mu_th_m2 * et * s / r), -gamma * (er * s + mu_th_m2 * et * c / r)


def c_star(*, bound_mps: float, gamma: float, lumped_unknown_mps: tuple[float, float] | None = None) -> float:
    """c* of (S-32, corrected): (T*/gamma) sum_j |ln cosh(ph_j*) - ph_j* tanh(ph_j*)|, T_j = T* tanh(ph_j*).

    Without the true T, the upper bound 2 ln 2 T*/gamma (each bracket is below ln 2, §7).
    """
    if lumped_unknown_mps is None:
        return 2.0 * float(np.log(2.0)) * bound_mps / gamma
    total = 0.0
    for tj in lumped_unknown_mps:
        if abs(tj) >= bound_mps:
            raise ValueError(f"|T_j| = {abs(tj)} must be < T* = {bound_mps} (S-22)")
        ph = float(np.arctanh(tj / bound_mps))
        total += abs(float(np.log(np.cosh(ph))) - ph * tj / bound_mps)
    return bound_mps / gamma * total


def error_bounds(
    *, bound_mps: float, gamma: float, mu_th_m2: float, lumped_unknown_mps: tuple[float, float] | None = None
) -> tuple[float, float]:
    """Bounds from e_r^2/2 <= V(t) <= V(0) = c* (§7): (max |e_r| m, max |e_th| rad)."""
    c = c_star(bound_mps=bound_mps, gamma=gamma, lumped_unknown_mps=lumped_unknown_mps)
    return float(np.sqrt(2.0 * c)), float(np.sqrt(2.0 * c / mu_th_m2))
