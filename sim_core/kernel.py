"""The closed loop of :mod:`sim_core.closed_loop` as one compiled kernel (numba, DESIGN §2).

The same laws, term for term (CONTROL_SPEC §2 plant, §3–§4 guidance, §6 heading law and
loiter capture, §7 adaptive compensation, §9.1/§9.2 spacing, S-2 airspeed and turn-rate
limits), written on plain float arrays so that numba compiles the whole fixed-step RK4 loop:
:func:`run_chunk` integrates many steps of every batch member without returning to Python.
Use it through ``simulate(..., backend="numba")`` (:mod:`sim_core.compiled`), not directly.

Arrays: state ``(rows, B, n)`` (rows of :data:`sim_core.closed_loop.STATE_ROWS`, 3 or 7;
inertial ENU m, heading rad), mode ``(B, n)``, samples ``(steps, B, n)``. Parameters come
packed in one float vector (indices ``P_*``). Without numba the functions stay plain Python
(correct, slow) and :data:`NUMBA_AVAILABLE` is False; the simulator then refuses the backend.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from sim_core.closed_loop import DIFF_STEP_S, LoopParams
from sim_core.guidance import MIN_RANGE_M
from sim_core.heading import TRACK

try:
    import numba

    NUMBA_AVAILABLE = True
except ImportError:  # the numpy and scalar paths work without it
    NUMBA_AVAILABLE = False

__all__ = ["NUMBA_AVAILABLE", "OUT_ROWS", "SAMPLE_ROWS", "pack_params", "run_chunk"]

F64 = NDArray[np.float64]
Fn = TypeVar("Fn", bound=Callable[..., Any])

TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / TWO_PI
_R2_MIN = MIN_RANGE_M**2
_H = DIFF_STEP_S
(P_RD, P_V0, P_DV, P_VMIN, P_VMAX, P_WMAX, P_K, P_SPACING) = range(8)
(P_TPX, P_TPY, P_TVX, P_TVY, P_WX, P_WY, P_BOUND, P_GAMMA, P_KAPPA, P_MU, P_TOL) = range(8, 19)
N_PARAMS = 19
OUT_ROWS = ("airspeed", "turn_rate", "speed", "range", "bearing", "heading_cmd", "est_x", "est_y", "clipped")
"""Rows of an output block (:class:`~sim_core.closed_loop.LoopOutputs` fields; clipped as 0/1)."""
(O_U1, O_U2, O_V, O_R, O_TH, O_PSIC, O_TXH, O_TYH, O_CLIP) = range(9)
N_OUT = 9
SAMPLE_ROWS = ("x", "y", "heading", *OUT_ROWS)
"""Rows of the recorded samples: state position and heading at the sample, then the outputs."""
# rows of one command evaluation (§7 N and its ingredients), relative to its block
(W_RX, W_RY, W_R2, W_R, W_TH, W_V, W_NX, W_NY, W_TXH, W_TYH, W_RP, W_THP, W_PCD) = range(13)
_W = 13
# one batch member's workspace Z (rows x n): state blocks of 7 rows (3 used without adaptation),
# the mode (bearing reference, adapting 0/1, phase, loiter sign), the outputs and three command
# blocks (at (t, s) and at the two difference points, §7 step 3). Row offsets only: the compiled
# helpers take one array, because every array argument of a call costs reference counting.
(Z_Y, Z_YS, Z_K1, Z_K2, Z_K3, Z_K4, Z_SP) = range(0, 49, 7)
(Z_REF, Z_ON, Z_PH, Z_SG) = range(49, 53)
Z_O = 53
Z_W = Z_O + 9
Z_ROWS = Z_W + 3 * _W


def _jit(fn: Fn) -> Fn:
    if not NUMBA_AVAILABLE:
        return fn
    try:
        return cast(Fn, numba.njit(cache=True, fastmath=False, error_model="numpy")(fn))
    except RuntimeError:  # no writable cache location (read-only install): compile once per process
        return cast(Fn, numba.njit(cache=False, fastmath=False, error_model="numpy")(fn))


def _inline(fn: Fn) -> Fn:
    """A helper compiled into its single call site (array arguments of a call cost reference counting)."""
    if not NUMBA_AVAILABLE:
        return fn
    return cast(Fn, numba.njit(inline="always", fastmath=False, error_model="numpy")(fn))


def pack_params(p: LoopParams) -> F64:
    """The float parameters of ``p`` in kernel order; ValueError for per-vehicle target arrays."""
    values = [*p.target_position_m, *p.target_velocity_mps]
    if not all(isinstance(v, int | float) for v in values):
        raise ValueError("the compiled kernel takes one scalar target track (no per-vehicle arrays)")
    out = np.zeros(N_PARAMS)
    out[[P_RD, P_V0, P_DV, P_VMIN, P_VMAX, P_WMAX, P_K, P_SPACING]] = (
        p.radius_m,
        p.nominal_mps,
        p.delta_max_mps,
        p.airspeed_min_mps,
        p.airspeed_max_mps,
        p.turn_rate_max_radps,
        p.heading_gain_per_s,
        p.spacing_rad,
    )
    out[[P_TPX, P_TPY, P_TVX, P_TVY, P_WX, P_WY]] = (*values, *p.wind_mps)
    out[[P_BOUND, P_GAMMA, P_KAPPA, P_MU, P_TOL]] = (p.bound_mps, p.gamma, p.kappa, p.mu_th_m2, p.capture_tolerance_rad)
    return out


@_jit
def _wrap(a: float) -> float:
    """(-pi, pi], as :func:`sim_core.angles.wrap` (multiplication by 1/2pi, same rounding)."""
    return a + TWO_PI * math.floor((math.pi - a) * _INV_TWO_PI)


@_inline
def _command(t: float, Z: F64, src: int, wk: int, P: F64, ring: bool, adaptive: bool) -> None:
    """Geometry, spacing speeds (§9.1/§9.2) and, when adaptive, N = f + T_hat + v_s e_t (§7):
    state rows at ``src``, results in the command block at ``wk``."""
    n = Z.shape[1]
    tx = P[P_TPX] + P[P_TVX] * t
    ty = P[P_TPY] + P[P_TVY] * t
    for i in range(n):
        rx = Z[src, i] - tx
        ry = Z[src + 1, i] - ty
        r2 = max(rx * rx + ry * ry, _R2_MIN)
        ref = Z[Z_REF, i]
        d = math.atan2(ry, rx) - ref
        Z[wk + W_RX, i], Z[wk + W_RY, i], Z[wk + W_R2, i], Z[wk + W_R, i] = rx, ry, r2, math.sqrt(r2)
        Z[wk + W_TH, i] = ref + (d - TWO_PI * np.rint(d * _INV_TWO_PI))
    rd, v0, dv = P[P_RD], P[P_V0], P[P_DV]
    th, q, v = wk + W_TH, wk + W_R2, wk + W_V
    if n == 1:
        Z[v, 0] = v0
    elif ring:
        for i in range(n):
            prev = Z[th, i - 1] if i > 0 else Z[th, n - 1] - TWO_PI
            nxt = Z[th, i + 1] if i < n - 1 else Z[th, 0] + TWO_PI
            e = 0.5 * ((Z[th, i] - prev) - (nxt - Z[th, i]))
            big = Z[q, i - 1] + Z[q, i] + Z[q, (i + 1) % n]
            Z[v, i] = v0 - dv * math.tanh(e) * (Z[q, i] + rd**2) / big
    else:
        Z[v, n - 1] = v0
        for i in range(n - 1):
            e = _wrap(Z[th, i + 1] - Z[th, i] - P[P_SPACING])
            Z[v, i] = v0 + dv * math.tanh(e) * (Z[q, i] + rd**2) / (Z[q, i] + Z[q, i + 1])
    if not adaptive:
        return
    rd2 = rd * rd
    for i in range(n):
        x, y, vi, theta = Z[wk + W_RX, i], Z[wk + W_RY, i], Z[v, i], Z[th, i]
        if Z[Z_ON, i] != 0.0:
            txh, tyh = P[P_BOUND] * math.tanh(Z[src + 3, i]), P[P_BOUND] * math.tanh(Z[src + 4, i])
            rp, thp = Z[src + 5, i], Z[src + 6, i]
        else:  # before capture e_r = e_th = 0, so v_s = 0 and N = f (§7 step 1)
            txh, tyh, rp, thp = 0.0, 0.0, Z[wk + W_R, i], theta
        r2 = x * x + y * y
        r = math.sqrt(r2)
        den = r2 + rd2
        a, b = r2 - rd2, 2.0 * r * rd
        scale = -vi / (r * den)
        fx, fy = scale * (x * a + y * b), scale * (y * a - x * b)
        e_r = r - rp
        beta = 2.0 * vi * rd * r * (r + rp) * e_r / (den * (rp * rp + rd2))
        vs = -P[P_KAPPA] * vi * math.tanh(_wrap(theta - thp)) + beta
        Z[wk + W_NX, i] = fx + txh - vs * y / r
        Z[wk + W_NY, i] = fy + tyh + vs * x / r
        Z[wk + W_TXH, i], Z[wk + W_TYH, i], Z[wk + W_RP, i], Z[wk + W_THP, i] = txh, tyh, rp, thp


@_inline
def _rates(t: float, Z: F64, src: int, dst: int, P: F64, flags: NDArray[np.bool_]) -> None:
    """State derivative (rows at ``dst``) and outputs (rows at ``Z_O``) at (t, state rows at ``src``):
    twin of ``closed_loop_rates`` (§2–§9)."""
    ring, adaptive, loiter = flags[0], flags[1], flags[2]
    n = Z.shape[1]
    rd, vmin, vmax, wmax, k = P[P_RD], P[P_VMIN], P[P_VMAX], P[P_WMAX], P[P_K]
    w, o = Z_W, Z_O
    for ev in range(3 if adaptive else 1):
        tc, sc = t, src
        if ev > 0:  # psi_c_dot by central directional difference along the state derivative (§7 step 3)
            h = _H if ev == 1 else -_H
            for j in range(7):
                if j != 2:
                    for i in range(n):
                        Z[Z_SP + j, i] = Z[src + j, i] + h * Z[dst + j, i]
            tc, sc = t + h, Z_SP
        _command(tc, Z, sc, w + ev * _W, P, ring, adaptive)
        if ev > 0:
            continue
        for i in range(n):
            psi = Z[src + 2, i]
            tt = math.tan(0.5 * psi)
            t2 = tt * tt
            inv = 1.0 / (1.0 + t2)
            cpsi, spsi = (1.0 - t2) * inv, 2.0 * tt * inv
            r, theta, v = Z[w + W_R, i], Z[w + W_TH, i], Z[w + W_V, i]
            demand = v if not adaptive else math.hypot(Z[w + W_NX, i], Z[w + W_NY, i])
            u1 = min(max(demand, vmin), vmax)
            Z[o + O_U1, i], Z[o + O_V, i], Z[o + O_R, i], Z[o + O_TH, i] = u1, v, r, theta
            Z[o + O_CLIP, i] = 1.0 if u1 != demand else 0.0
            Z[dst, i] = u1 * cpsi + P[P_WX]
            Z[dst + 1, i] = u1 * spsi + P[P_WY]
            if not adaptive:
                # direction of f (§3-§4) and the exact psi_d_dot (§4)
                rx, ry, r2 = Z[w + W_RX, i], Z[w + W_RY, i], Z[w + W_R2, i]
                Z[o + O_PSIC, i] = theta - 2.0 * math.atan(rd / r) + math.pi
                vx, vy = Z[dst, i] - P[P_TVX], Z[dst + 1, i] - P[P_TVY]
                Z[w + W_PCD, i] = ((rx * vy - ry * vx) + (rx * vx + ry * vy) * (2.0 * rd * r / (r2 + rd * rd))) / r2
                Z[o + O_TXH, i] = Z[o + O_TYH, i] = 0.0
                continue
            Z[o + O_PSIC, i] = math.atan2(Z[w + W_NY, i], Z[w + W_NX, i])
            Z[o + O_TXH, i], Z[o + O_TYH, i] = Z[w + W_TXH, i], Z[w + W_TYH, i]
            if Z[Z_ON, i] != 0.0:
                rp = Z[w + W_RP, i]
                e_r, e_th = r - rp, _wrap(theta - Z[w + W_THP, i])
                c, sn = math.cos(theta), math.sin(theta)
                Z[dst + 3, i] = -P[P_GAMMA] * (e_r * c - P[P_MU] * e_th * sn / r)
                Z[dst + 4, i] = -P[P_GAMMA] * (e_r * sn + P[P_MU] * e_th * c / r)
                den = rp * rp + rd * rd
                Z[dst + 5, i] = -v * (rp * rp - rd * rd) / den
                Z[dst + 6, i] = 2.0 * v * rd / den
            else:
                Z[dst + 3, i] = Z[dst + 4, i] = Z[dst + 5, i] = Z[dst + 6, i] = 0.0
    if adaptive:
        wp, wm = w + _W, w + 2 * _W
        for i in range(n):
            nx, ny = Z[w + W_NX, i], Z[w + W_NY, i]
            ndx = (Z[wp + W_NX, i] - Z[wm + W_NX, i]) / (2 * _H)
            ndy = (Z[wp + W_NY, i] - Z[wm + W_NY, i]) / (2 * _H)
            n_abs = math.hypot(nx, ny)
            Z[w + W_PCD, i] = (nx * ndy - ny * ndx) / max(n_abs * n_abs, 1e-12)
    for i in range(n):  # §6: feedback + feed-forward, saturated; LOITER turns at the limit
        if loiter and Z[Z_PH, i] != TRACK:
            u2 = -Z[Z_SG, i] * wmax
        else:
            u2 = min(max(-k * _wrap(Z[src + 2, i] - Z[o + O_PSIC, i]) + Z[w + W_PCD, i], -wmax), wmax)
        Z[o + O_U2, i] = u2
        Z[dst + 2, i] = u2


@_inline
def _stage(Z: F64, rows: int, h: float, k: int) -> None:
    """Stage state Z[Z_YS] = y + h k (RK4), derivative rows at ``k``."""
    for q in range(rows):
        for i in range(Z.shape[1]):
            Z[Z_YS + q, i] = Z[Z_Y + q, i] + h * Z[k + q, i]


@_jit
def run_chunk(
    S: F64,
    ref: F64,
    on: NDArray[np.bool_],
    phase: NDArray[np.int8],
    sign: F64,
    k0: int,
    k_end: int,
    n_steps: int,
    dt: float,
    P: F64,
    flags: NDArray[np.bool_],
    samples: F64,
    final_out: F64,
) -> None:
    """Steps ``k0 .. k_end - 1`` (of ``0 .. n_steps``) of every batch member, in place.

    Per step, as ``simulate``'s loop: the mode update at the step boundary (§6 loiter phase
    end, §7 adaptation start, continuous bearings §9.2), re-evaluation if the controller
    switched, the sample ``samples[:, k - k0]`` (rows :data:`SAMPLE_ROWS`, shape (rows, steps, B, n)),
    then one classical RK4 step of ``dt`` s with headings wrapped to (-pi, pi]. ``S`` (state),
    ``ref``/``on``/``phase`` (mode) carry over to the next chunk; ``final_out`` (rows
    :data:`OUT_ROWS`) holds the outputs of the last sample.
    """
    rows, n_batch, n = S.shape
    adaptive, loiter, tol = flags[1], flags[2], P[P_TOL]
    Z = np.zeros((Z_ROWS, n))
    h2 = 0.5 * dt
    for b in range(n_batch):
        for i in range(n):
            for q in range(rows):
                Z[Z_Y + q, i] = S[q, b, i]
            Z[Z_REF, i], Z[Z_SG, i] = ref[b, i], sign[b, i]
            Z[Z_ON, i] = 1.0 if on[b, i] else 0.0
            Z[Z_PH, i] = phase[b, i]
        t = k0 * dt
        done = False
        for k in range(k0, k_end):
            # evaluation 0 at (t, y) with the mode of the previous step, 1 after a mode switch,
            # 2-4 the RK4 stages: one call site of the inlined law
            for ev in range(5):
                src, dst, te = Z_Y, Z_K1, t
                if ev == 1:
                    changed = False
                    for i in range(n):
                        pe = _wrap(Z[Z_Y + 2, i] - Z[Z_O + O_PSIC, i])
                        if loiter and Z[Z_PH, i] != TRACK and pe * Z[Z_SG, i] <= 0.0:
                            Z[Z_PH, i] = TRACK
                            changed = True
                        if adaptive and Z[Z_ON, i] == 0.0 and abs(pe) < tol and Z[Z_PH, i] == TRACK:
                            Z[Z_Y + 3, i], Z[Z_Y + 4, i] = 0.0, 0.0
                            Z[Z_Y + 5, i], Z[Z_Y + 6, i] = Z[Z_O + O_R, i], Z[Z_O + O_TH, i]
                            Z[Z_ON, i] = 1.0
                            changed = True
                        Z[Z_REF, i] = Z[Z_O + O_TH, i]
                    if not changed:
                        continue
                elif ev >= 2:
                    if ev == 2:
                        j = k - k0
                        for i in range(n):
                            for q in range(3):
                                samples[q, j, b, i] = Z[Z_Y + q, i]
                            for m in range(N_OUT):
                                samples[3 + m, j, b, i] = Z[Z_O + m, i]
                        if k == n_steps:
                            done = True
                            break
                    h = dt if ev == 4 else h2
                    _stage(Z, rows, h, Z_K1 + 7 * (ev - 2))
                    src, dst, te = Z_YS, Z_K1 + 7 * (ev - 1), t + h
                _rates(te, Z, src, dst, P, flags)
            if done:
                break
            for q in range(rows):
                for i in range(n):
                    step = Z[Z_K1 + q, i] + 2.0 * (Z[Z_K2 + q, i] + Z[Z_K3 + q, i]) + Z[Z_K4 + q, i]
                    Z[Z_Y + q, i] = Z[Z_Y + q, i] + (dt / 6.0) * step
            for i in range(n):
                if Z[Z_Y + 2, i] > math.pi or Z[Z_Y + 2, i] <= -math.pi:
                    Z[Z_Y + 2, i] = _wrap(Z[Z_Y + 2, i])
            t = (k + 1) * dt
        for i in range(n):
            for q in range(rows):
                S[q, b, i] = Z[Z_Y + q, i]
            ref[b, i], on[b, i], phase[b, i] = Z[Z_REF, i], Z[Z_ON, i] != 0.0, int(Z[Z_PH, i])
            for m in range(N_OUT):
                final_out[m, b, i] = Z[Z_O + m, i]
