"""Predicted spacing convergence time from the graph's Laplacian spectrum and the gains (CONTROL_SPEC §5, §9).

Derivation (docs/control_laws.md "Predicted convergence"). On the circle (r_i = rd) each UAV's
bearing rate is ``thetadot_i = v_i / rd`` (§9, S-56), and the spacing laws become, in the law's
own error variables:

* ring (§9.2): ``e = L theta / 2`` with L the ring Laplacian, ``v_i = v0 - (2 dV / 3) tanh(e_i)``,
  so ``edot = -(dV / (3 rd)) L tanh(e)``; linearised, the modes of L decay at
  ``sigma_m = (dV / (3 rd)) lambda_m`` and the slowest is set by the smallest nonzero eigenvalue
  ``lambda_1 = 2 - 2 cos(2 pi / n)``;
* chain (§9.1): ``edot = -(dV / rd) M tanh(e)`` with M the chain Laplacian restricted to the
  followers (upper bidiagonal, every eigenvalue 1): ONE rate ``sigma = dV / rd`` of algebraic
  multiplicity n - 1 (a Jordan block), so the last follower's error decays like
  ``e^{-sigma t} sum_{k < n-1} (sigma t)^k / k!``.

The airspeed bound ``|v_i - v0| <= dV`` (the tanh) limits the rates while an error is large: for
the scalar law ``edot = -sigma tanh(e)`` the exact solution is ``sinh e(t) = sinh e0 e^{-sigma t}``,
so an error ``E`` above ~1 rad first shrinks at the constant saturated rate and then
exponentially; the prediction uses ``ln(sinh E / sinh eps)`` in place of ``ln(E / eps)``.

The UAVs must also reach the circle: each flies the ideal field of §5 from its start
(``sim_core.analytic``), and its bearing at the time ``t_c`` the last one is within ``band_m`` of rd
is read off the same closed form (at speed v0). The spacing law acts during that approach too, at
nearly its on-circle rates once r is near rd (the weights ``(r_i^2 + rd^2) / R_i^2`` tend to their
circle values), so the prediction is ``max(t_c, T_spacing)``, with ``T_spacing`` the time for the
errors the approach leaves (those at t_c) to fall below eps, counted from the start.

Pure numpy; angles in radians, SI units. Accuracy against the full closed loop: docs/control_laws.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from sim_core.analytic import sweep_at_time, time_to_radius_band
from sim_core.angles import TWO_PI
from sim_core.formation import graph_of

__all__ = ["ConvergencePrediction", "laplacian_rate", "predict_convergence", "spacing_time_s"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ConvergencePrediction:
    """What :func:`predict_convergence` answers (times in s, rates in 1/s)."""

    architecture: str
    n: int
    lambda_min: float
    """Smallest nonzero real part of the graph Laplacian's eigenvalues (§9.4)."""
    rate_per_s: float
    """Slowest linearised spacing rate sigma."""
    multiplicity: int
    """Size of the slowest mode's Jordan block (chain: n - 1; ring: 1)."""
    capture_s: float
    """Time until every UAV is within the band of the circle (§5, ideal field)."""
    spacing_s: float
    """Time for the spacing errors left at capture_s to fall below the tolerance."""
    total_s: float
    """max(capture_s, spacing_s): the predicted spacing convergence time from the start."""
    initial_error_max_deg: float
    """Largest spacing error when the spacing dynamics start (at capture_s)."""

    def as_dict(self) -> dict[str, float | int | str]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def laplacian_rate(
    architecture: str, n: int, *, airspeed_delta_max_mps: float, radius_m: float
) -> tuple[float, float, int]:
    """``(lambda_min, sigma, multiplicity)`` of the slowest spacing mode (module docstring)."""
    if n < 2:
        raise ValueError(f"a formation needs n >= 2 UAVs, not {n}")
    if architecture not in ("ring", "chain"):
        raise ValueError(f"architecture must be 'ring' or 'chain', not {architecture!r}")
    kind: Literal["chain", "ring"] = "ring" if architecture == "ring" else "chain"
    ev = graph_of(kind, [str(i) for i in range(n)]).eigenvalues().real
    nonzero = ev[ev > 1e-9]
    lam = float(nonzero.min())
    if architecture == "ring":
        return lam, airspeed_delta_max_mps / (3.0 * radius_m) * lam, 1
    return lam, airspeed_delta_max_mps / radius_m * lam, int(np.sum(np.abs(ev - lam) < 1e-6))


def _saturated_log(e: float, eps: float) -> float:
    """``ln(sinh e / sinh eps)`` (>= 0): the scalar tanh law's time to go from e to eps, times sigma."""
    if e <= eps:
        return 0.0
    return math.log(math.sinh(min(e, 20.0)) / math.sinh(eps)) + max(0.0, e - 20.0)


MODAL_MAX_N = 400
"""Up to this many UAVs the linear solution is evaluated mode by mode; above, the slowest mode alone."""


def _linear_errors(architecture: str, errors0: F64, sigma_unit: float, t: F64) -> F64:
    """(len(t), n) errors of the linearised law at times t from ``errors0`` (module docstring):
    ring gap errors ``exp(-sigma_unit L t) dg0`` through L's eigenvectors (L symmetric); chain
    ``e^{-sigma t} sum_k (sigma t)^k / k! N^k e0`` (N: the shift to the UAV ahead)."""
    n = errors0.size
    if architecture == "ring":
        lam, vec = np.linalg.eigh(graph_of("ring", [str(i) for i in range(n)]).laplacian)
        coeff = vec.T @ errors0
        decay = np.exp(-sigma_unit * np.outer(t, lam))
        out: F64 = (decay * coeff) @ vec.T
        return out
    x = sigma_unit * t
    out = np.zeros((t.size, n))
    term = np.exp(-x)  # e^{-x} x^k / k!, k = 0
    for k in range(n):
        shifted = np.zeros(n)
        shifted[: n - k] = errors0[k:]
        out += np.outer(term, shifted)
        term = term * x / (k + 1)
    return out


def spacing_time_s(
    architecture: str, errors_rad: F64, *, rate_per_s: float, multiplicity: int, unit_rate_per_s: float, tol_rad: float
) -> float:
    """Time for the spacing errors ``errors_rad`` (the metrics' errors, slot order) to stay below
    ``tol_rad``: the linearised solution evaluated exactly (up to MODAL_MAX_N UAVs; the slowest
    mode ``ln(E/eps)/sigma`` above), plus the delay of the airspeed bound,
    ``(ln(sinh E / sinh eps) - ln(E / eps)) / sigma_eff`` with E the largest error of the law's own
    variable (a ring's ``(g_{i-1} - g_i) / 2``, a chain's gap error) and
    ``sigma_eff = ln(E / eps) / t_linear`` the rate the linear solution settles at (module docstring)."""
    e = np.abs(np.asarray(errors_rad, dtype=np.float64))
    e_max = float(e.max()) if e.size else 0.0
    if e_max <= tol_rad:
        return 0.0
    lin_log = math.log(e_max / tol_rad)
    # the airspeed bound's delay, in units of 1/rate: the tanh saturates on the LAW's error, which
    # for a ring is (g_{i-1} - g_i) / 2 (§9.2), for a chain the gap error itself (§9.1)
    signed = np.asarray(errors_rad, dtype=np.float64)
    e_law = float(np.max(np.abs(np.roll(signed, 1) - signed))) / 2.0 if architecture == "ring" else e_max
    extra = _saturated_log(e_law, tol_rad) - math.log(e_law / tol_rad) if e_law > tol_rad else 0.0
    if e.size > MODAL_MAX_N:
        return (lin_log * (multiplicity if multiplicity > 1 else 1) + extra) / rate_per_s
    horizon = (math.log(e_max / tol_rad) + 3.0 * multiplicity + 5.0) / rate_per_s
    t = np.linspace(0.0, horizon, 4001)
    err = np.abs(_linear_errors(architecture, np.asarray(errors_rad, dtype=np.float64), unit_rate_per_s, t)).max(axis=1)
    bad = np.flatnonzero(err >= tol_rad)
    t_lin = float(t[min(bad[-1] + 1, t.size - 1)]) if bad.size else 0.0
    # the delay at the rate the linear solution actually settles with (a single mode: the exact sinh form)
    effective = lin_log / t_lin if t_lin > 0 else rate_per_s
    return t_lin + extra / effective


def _errors(theta: F64, architecture: str, spacing_rad: float) -> F64:
    """The architecture's spacing errors (rad) of bearings in slot order (metrics' definitions)."""
    if architecture == "ring":
        g = np.mod(np.diff(np.append(theta, theta[0] + TWO_PI)), TWO_PI)
        return np.asarray((g - TWO_PI / theta.size + math.pi) % TWO_PI - math.pi, dtype=np.float64)
    d = np.diff(theta) - spacing_rad
    return np.asarray((d + math.pi) % TWO_PI - math.pi, dtype=np.float64)


def predict_convergence(
    architecture: str,
    positions_m: F64,
    *,
    target_m: tuple[float, float],
    radius_m: float,
    nominal_airspeed_mps: float,
    airspeed_delta_max_mps: float,
    spacing_rad: float | None = None,
    tol_rad: float = math.radians(1.0),
    band_m: float = 10.0,
) -> ConvergencePrediction:
    """The predicted spacing convergence of ``positions_m`` ((n, 2) ENU m, slot order) around a
    stationary target (module docstring). ``spacing_rad``: a chain's theta_d (default 2 pi / n)."""
    p = np.asarray(positions_m, dtype=np.float64).reshape(-1, 2)
    n = p.shape[0]
    lam, sigma, mult = laplacian_rate(architecture, n, airspeed_delta_max_mps=airspeed_delta_max_mps, radius_m=radius_m)
    dx, dy = p[:, 0] - target_m[0], p[:, 1] - target_m[1]
    r0 = np.hypot(dx, dy)
    theta0 = np.arctan2(dy, dx)
    v = nominal_airspeed_mps
    t_c = max(time_to_radius_band(band_m, r0_m=float(r), radius_m=radius_m, speed_mps=v) for r in r0)
    swept = np.array([float(sweep_at_time(t_c, r0_m=float(r), radius_m=radius_m, speed_mps=v)) for r in r0])
    theta_c = theta0 + swept  # CCW travel on the field (§3)
    errors = _errors(theta_c, architecture, TWO_PI / n if spacing_rad is None else spacing_rad)
    unit = airspeed_delta_max_mps / ((3.0 if architecture == "ring" else 1.0) * radius_m)
    t_sp = spacing_time_s(
        architecture, errors, rate_per_s=sigma, multiplicity=mult, unit_rate_per_s=unit, tol_rad=tol_rad
    )
    return ConvergencePrediction(architecture, n, lam, sigma, mult, t_c, t_sp, max(t_c, t_sp),
                                 math.degrees(float(np.max(np.abs(errors))) if errors.size else 0.0))  # fmt: skip
