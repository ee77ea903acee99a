"""Distributed spacing laws on the standoff circle (CONTROL_SPEC §9.1–§9.2).

Arrays are in **slot order** along the last axis: ``theta[..., i]`` is the bearing of the
UAV in slot i (rad, seen from the target), ``r2[..., i]`` its squared range (m^2). Leading
axes are free batch dimensions (fleet, Monte Carlo runs).

Chain (§9.1): the last slot is the leader; slot i follows slot i+1 with the wrapped error
``e_i = wrap(theta_{i+1} - theta_i - theta_d)``.
Ring (§9.2): bearings must be *continuous in time* (:func:`continuous_ring_bearings` sets
them up once, :func:`sim_core.angles.unwrap_to` keeps them continuous); the closing
neighbours use ``theta_0 = theta_n - 2 pi`` and ``theta_{n+1} = theta_1 + 2 pi``, so the gaps
always sum to 2 pi and re-wrapping them — the known failure mode — never happens here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_core.angles import TWO_PI, wrap

__all__ = [
    "ccw_gaps",
    "chain_errors",
    "chain_speeds",
    "continuous_ring_bearings",
    "ring_errors",
    "ring_gap_errors",
    "ring_gaps",
    "ring_speeds",
]

F64 = NDArray[np.float64]


def chain_errors(theta_rad: ArrayLike, *, spacing_rad: float) -> F64:
    """e_i = wrap(theta_{i+1} - theta_i - theta_d), i = 1..n-1 (§9.1, corrects S-58); shape (..., n-1)."""
    th = np.asarray(theta_rad, dtype=np.float64)
    return wrap(th[..., 1:] - th[..., :-1] - spacing_rad)


def chain_speed_local(
    theta_rad: ArrayLike,
    r2_m2: ArrayLike,
    theta_ahead_rad: ArrayLike,
    r2_ahead_m2: ArrayLike,
    *,
    radius_m: float,
    nominal_mps: float,
    delta_max_mps: float,
    spacing_rad: float,
) -> F64:
    """One follower's chain speed from its own and the UAV-ahead's (r^2, theta) only (§9.1, S-58).

    ``v_i = v0 + dV tanh(e_i) (r_i^2 + rd^2)/(r_i^2 + r_{i+1}^2)``, ``e_i = wrap(theta_{i+1} - theta_i - theta_d)``.
    """
    r2 = np.asarray(r2_m2, dtype=np.float64)
    e = wrap(np.asarray(theta_ahead_rad, dtype=np.float64) - np.asarray(theta_rad, dtype=np.float64) - spacing_rad)
    v: F64 = nominal_mps + delta_max_mps * np.tanh(e) * (r2 + radius_m**2) / (r2 + np.asarray(r2_ahead_m2))
    return v


def chain_speeds(
    theta_rad: ArrayLike,
    r2_m2: ArrayLike,
    *,
    radius_m: float,
    nominal_mps: float,
    delta_max_mps: float,
    spacing_rad: float,
) -> F64:
    """Chain spacing speeds v_i (m/s) of a whole fleet, §9.1 (S-58): leader (last slot) flies v0."""
    th = np.asarray(theta_rad, dtype=np.float64)
    r2 = np.asarray(r2_m2, dtype=np.float64)
    v = np.empty(np.broadcast_shapes(th.shape, r2.shape), dtype=np.float64)
    v[..., -1] = nominal_mps
    if th.shape[-1] > 1:
        v[..., :-1] = chain_speed_local(
            th[..., :-1],
            r2[..., :-1],
            th[..., 1:],
            r2[..., 1:],
            radius_m=radius_m,
            nominal_mps=nominal_mps,
            delta_max_mps=delta_max_mps,
            spacing_rad=spacing_rad,
        )
    return v


def ring_speed_local(
    gap_prev_rad: ArrayLike,
    gap_next_rad: ArrayLike,
    r2_prev_m2: ArrayLike,
    r2_m2: ArrayLike,
    r2_next_m2: ArrayLike,
    *,
    radius_m: float,
    nominal_mps: float,
    delta_max_mps: float,
) -> F64:
    """One UAV's ring speed from its two *continuous* gaps and three ranges only (§9.2, S-67).

    ``e_i = (g_{i-1} - g_i)/2`` with ``g_{i-1} = theta_i - theta_{i-1}``, ``g_i = theta_{i+1} - theta_i``;
    ``v_i = v0 - dV tanh(e_i) (r_i^2 + rd^2)/(r_{i-1}^2 + r_i^2 + r_{i+1}^2)``. Needs no knowledge of n.
    """
    r2 = np.asarray(r2_m2, dtype=np.float64)
    e = 0.5 * (np.asarray(gap_prev_rad, dtype=np.float64) - np.asarray(gap_next_rad, dtype=np.float64))
    big = np.asarray(r2_prev_m2) + r2 + np.asarray(r2_next_m2)
    v: F64 = nominal_mps - delta_max_mps * np.tanh(e) * (r2 + radius_m**2) / big
    return v


def _cyclic(values: F64, closing_offset: float) -> tuple[F64, F64]:
    """(previous, next) along the last axis, cyclic, the closing pair shifted by -/+ offset."""
    prev = np.empty_like(values)
    nxt = np.empty_like(values)
    prev[..., 1:] = values[..., :-1]
    prev[..., 0] = values[..., -1] - closing_offset
    nxt[..., :-1] = values[..., 1:]
    nxt[..., -1] = values[..., 0] + closing_offset
    return prev, nxt


def _ring_neighbours(theta: F64) -> tuple[F64, F64]:
    return _cyclic(theta, TWO_PI)


def ring_errors(theta_cont_rad: ArrayLike) -> F64:
    """e_i = theta_i - (theta_{i-1} + theta_{i+1})/2 with continuous bearings (§9.2, S-67)."""
    th = np.asarray(theta_cont_rad, dtype=np.float64)
    prev, nxt = _ring_neighbours(th)
    return th - 0.5 * (prev + nxt)


def ring_gaps(theta_cont_rad: ArrayLike) -> F64:
    """Continuous gaps g_i = theta_{i+1} - theta_i, theta_{n+1} = theta_1 + 2 pi; they sum to 2 pi."""
    th = np.asarray(theta_cont_rad, dtype=np.float64)
    _, nxt = _ring_neighbours(th)
    return nxt - th


def ring_gap_errors(theta_cont_rad: ArrayLike) -> F64:
    """Ring error signal per gap: wrap(g_i - 2 pi/n) (rad)."""
    th = np.asarray(theta_cont_rad, dtype=np.float64)
    return wrap(ring_gaps(th) - TWO_PI / th.shape[-1])


def ring_speeds(
    theta_cont_rad: ArrayLike,
    r2_m2: ArrayLike,
    *,
    radius_m: float,
    nominal_mps: float,
    delta_max_mps: float,
) -> F64:
    """Ring spacing speeds (m/s) of a whole fleet with continuous bearings, §9.2 (corrects S-67)."""
    th = np.asarray(theta_cont_rad, dtype=np.float64)
    r2 = np.broadcast_to(np.asarray(r2_m2, dtype=np.float64), th.shape)
    if th.shape[-1] == 1:
        return np.full(th.shape, nominal_mps, dtype=np.float64)
    prev, nxt = _ring_neighbours(th)
    r2_prev, r2_next = _cyclic(r2, 0.0)
    return ring_speed_local(
        th - prev,
        nxt - th,
        r2_prev,
        r2,
        r2_next,
        radius_m=radius_m,
        nominal_mps=nominal_mps,
        delta_max_mps=delta_max_mps,
    )


def continuous_ring_bearings(theta_rad: ArrayLike) -> F64:
    """Initial continuous bearings in ring (slot) order (§9.2 "angle handling").

    When the slot order is a cyclic CCW order, each bearing is placed so that the gap from
    its predecessor lies in [0, 2 pi): every gap, the closing one included, is then in
    [0, 2 pi) as §9.2 requires. For any other order no such initialisation exists; each
    bearing then takes the shortest step from its predecessor (the gap sum is still 2 pi by
    construction). This is the convention behind CONTROL_SPEC §12 (c), seed numbering.
    """
    th = np.array(theta_rad, dtype=np.float64)
    step = th[..., 1:] - th[..., :-1]
    ccw_step = step - TWO_PI * np.floor(step / TWO_PI)
    is_ccw = ccw_step.sum(axis=-1, keepdims=True) <= TWO_PI
    step = np.where(is_ccw, ccw_step, wrap(step))
    out = np.empty_like(th)
    out[..., :1] = wrap(th[..., :1])
    out[..., 1:] = out[..., :1] + np.cumsum(step, axis=-1)
    return out


def ccw_gaps(theta_rad: ArrayLike) -> F64:
    """CCW angular gaps in slot order, each in [0, 2 pi): wrap2pi(theta_{i+1} - theta_i), cyclic."""
    th = np.asarray(theta_rad, dtype=np.float64)
    g = np.roll(th, -1, axis=-1) - th
    return g - TWO_PI * np.floor(g / TWO_PI)
