"""The same closed loop as :mod:`sim_core.closed_loop`, written as a plain per-UAV Python loop.

Two uses: (1) the path for small unbatched fleets when numba is not installed (numpy's per-call
overhead dominates there; CONTROL_SPEC §12 scenarios have n <= 4; with numba the compiled
kernel of :mod:`sim_core.kernel` takes them); (2) an independent implementation the
vectorised code is tested against (tests require agreement to 1e-12), and the baseline of
``bench/sim.py``. Only unbatched state arrays ``(7, n)`` are accepted.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim_core.angles import TWO_PI, wrap_scalar
from sim_core.closed_loop import DIFF_STEP_S, LoopMode, LoopOutputs, LoopParams
from sim_core.guidance import MIN_RANGE_M
from sim_core.heading import TRACK, heading_rate_command_scalar
from sim_core.kinematics import track_position

__all__ = ["scalar_rates"]

F64 = NDArray[np.float64]
_R2_MIN = MIN_RANGE_M**2


def _speeds(theta: list[float], r2: list[float], p: LoopParams) -> list[float]:
    """Spacing-law speeds per slot (§9.1 chain, §9.2 ring), one UAV at a time."""
    n = len(theta)
    v0, dv, rd2 = p.nominal_mps, p.delta_max_mps, p.radius_m * p.radius_m
    out = [v0] * n
    if n == 1:
        return out
    if p.architecture == "chain":
        for i in range(n - 1):
            e = wrap_scalar(theta[i + 1] - theta[i] - p.spacing_rad)
            out[i] = v0 + dv * math.tanh(e) * (r2[i] + rd2) / (r2[i] + r2[i + 1])
        return out
    for i in range(n):
        prev = theta[i - 1] - (TWO_PI if i == 0 else 0.0)
        nxt = theta[0] + TWO_PI if i == n - 1 else theta[i + 1]
        e = theta[i] - 0.5 * (prev + nxt)
        big = r2[i - 1] + r2[i] + r2[(i + 1) % n]
        out[i] = v0 - dv * math.tanh(e) * (r2[i] + rd2) / big
    return out


def _geometry(t: float, xs: list[float], ys: list[float], ref: list[float], p: LoopParams):  # type: ignore[no-untyped-def]
    tx, ty = track_position(t, position_m=p.target_position_m, velocity_mps=p.target_velocity_mps)
    rx = [x - tx for x in xs]
    ry = [y - ty for y in ys]
    r2 = [max(a * a + b * b, _R2_MIN) for a, b in zip(rx, ry, strict=True)]
    theta = [c + wrap_scalar(math.atan2(b, a) - c) for a, b, c in zip(rx, ry, ref, strict=True)]
    return rx, ry, r2, theta


def _command(t: float, s: list[list[float]], mode: LoopMode, on: list[bool], p: LoopParams):  # type: ignore[no-untyped-def]
    """N = f + T_hat + v_s e_t per UAV (§7); returns N lists, estimates, v, r, theta, r_p, theta_p."""
    rx, ry, r2, theta = _geometry(t, s[0], s[1], mode.theta_ref_rad.tolist(), p)
    v = _speeds(theta, r2, p)
    rd, rd2 = p.radius_m, p.radius_m * p.radius_m
    nx, ny, txh, tyh, rs, rps, thps = [], [], [], [], [], [], []
    for i in range(len(rx)):
        r = math.sqrt(r2[i])
        den = r2[i] + rd2
        scale = -v[i] / (r * den)
        a, b = r2[i] - rd2, 2.0 * r * rd
        fx, fy = scale * (rx[i] * a + ry[i] * b), scale * (ry[i] * a - rx[i] * b)
        if on[i]:
            ex, ey = p.bound_mps * math.tanh(s[3][i]), p.bound_mps * math.tanh(s[4][i])
            rp, thp = s[5][i], s[6][i]
            e_r = r - rp
            e_th = wrap_scalar(theta[i] - thp)
            beta = 2.0 * v[i] * rd * r * (r + rp) * e_r / (den * (rp * rp + rd2))
            vs = -p.kappa * v[i] * math.tanh(e_th) + beta
        else:
            ex = ey = vs = 0.0
            rp, thp = r, theta[i]
        nx.append(fx + ex - vs * ry[i] / r)
        ny.append(fy + ey + vs * rx[i] / r)
        txh.append(ex)
        tyh.append(ey)
        rs.append(r)
        rps.append(rp)
        thps.append(thp)
    return nx, ny, txh, tyh, v, rs, theta, rps, thps, rx, ry, r2


def scalar_rates(t: float, y: F64, mode: LoopMode, p: LoopParams) -> tuple[F64, LoopOutputs]:
    """Per-UAV twin of :func:`sim_core.closed_loop.closed_loop_rates` for ``y`` of shape (7, n)."""
    if y.ndim != 2:
        raise ValueError(f"scalar path takes unbatched state (7, n), got {y.shape}")
    s = y.tolist()
    n = len(s[0])
    on = mode.adapting.tolist()
    rd, rd2 = p.radius_m, p.radius_m * p.radius_m
    vmin, vmax, wmax, k = p.airspeed_min_mps, p.airspeed_max_mps, p.turn_rate_max_radps, p.heading_gain_per_s
    wx, wy = p.wind_mps
    vtx, vty = p.target_velocity_mps
    dy = [[0.0] * n for _ in range(len(s))]
    u1s, u2s, psics, clip = [0.0] * n, [0.0] * n, [0.0] * n, [False] * n
    loiter = p.heading_capture == "loiter"
    phase = mode.loiter_phase.tolist()
    sign = mode.loiter_sign.tolist()
    if not p.adaptive:
        rx, ry, r2, theta = _geometry(t, s[0], s[1], mode.theta_ref_rad.tolist(), p)
        v = _speeds(theta, r2, p)
        rs = [math.sqrt(q) for q in r2]
        txh = tyh = [0.0] * n
        psi_c_dots = []
        for i in range(n):
            u1 = min(max(v[i], vmin), vmax)
            clip[i] = u1 != v[i]
            a, b = r2[i] - rd2, 2.0 * rs[i] * rd
            psics[i] = math.atan2(-(ry[i] * a - rx[i] * b), -(rx[i] * a + ry[i] * b))
            psi = s[2][i]
            xd = u1 * math.cos(psi) + wx
            yd = u1 * math.sin(psi) + wy
            dy[0][i], dy[1][i] = xd, yd
            vx, vy = xd - vtx, yd - vty
            psi_c_dots.append(
                (rx[i] * vy - ry[i] * vx) / r2[i] + 2.0 * rd * (rx[i] * vx + ry[i] * vy) / (rs[i] * (r2[i] + rd2))
            )
            u1s[i] = u1
    else:
        nx, ny, txh, tyh, v, rs, theta, rps, thps, rx, ry, r2 = _command(t, s, mode, on, p)
        for i in range(n):
            na = math.hypot(nx[i], ny[i])
            u1 = min(max(na, vmin), vmax)
            clip[i] = u1 != na
            u1s[i] = u1
            psics[i] = math.atan2(ny[i], nx[i])
            psi = s[2][i]
            dy[0][i] = u1 * math.cos(psi) + wx
            dy[1][i] = u1 * math.sin(psi) + wy
            if on[i]:
                e_r = rs[i] - rps[i]
                e_th = wrap_scalar(theta[i] - thps[i])
                c, sn = math.cos(theta[i]), math.sin(theta[i])
                dy[3][i] = -p.gamma * (e_r * c - p.mu_th_m2 * e_th * sn / rs[i])
                dy[4][i] = -p.gamma * (e_r * sn + p.mu_th_m2 * e_th * c / rs[i])
                den = rps[i] * rps[i] + rd2
                dy[5][i] = -v[i] * (rps[i] * rps[i] - rd2) / den
                dy[6][i] = 2.0 * v[i] * rd / den
        h = DIFF_STEP_S
        plus = [[a + h * b for a, b in zip(row, drow, strict=True)] for row, drow in zip(s, dy, strict=True)]
        minus = [[a - h * b for a, b in zip(row, drow, strict=True)] for row, drow in zip(s, dy, strict=True)]
        nxp, nyp = _command(t + h, plus, mode, on, p)[:2]
        nxm, nym = _command(t - h, minus, mode, on, p)[:2]
        psi_c_dots = []
        for i in range(n):
            ndx, ndy = (nxp[i] - nxm[i]) / (2 * h), (nyp[i] - nym[i]) / (2 * h)
            psi_c_dots.append((nx[i] * ndy - ny[i] * ndx) / max(nx[i] * nx[i] + ny[i] * ny[i], 1e-12))
    for i in range(n):
        u2 = heading_rate_command_scalar(
            s[2][i],
            psics[i],
            psi_c_dots[i],
            phase[i] if loiter else TRACK,
            sign[i],
            gain_per_s=k,
            turn_rate_max_radps=wmax,
        )
        u2s[i] = u2
        dy[2][i] = u2
    out = LoopOutputs(
        airspeed_mps=np.array(u1s),
        turn_rate_radps=np.array(u2s),
        spacing_speed_mps=np.array(v),
        range_m=np.array(rs),
        bearing_rad=np.array(theta),
        heading_cmd_rad=np.array(psics),
        estimate_x_mps=np.array(txh),
        estimate_y_mps=np.array(tyh),
        airspeed_clipped=np.array(clip),
    )
    return np.array(dy), out
