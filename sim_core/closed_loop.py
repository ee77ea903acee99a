"""The full closed loop of one fleet: plant (§2) + guidance (§3–§4) + heading law (§6) +
spacing law (§9.1/§9.2) + optional adaptive compensation (§7, §9.3), vectorised.

State array ``y`` has shape ``(7, *batch, n)`` with rows :data:`STATE_ROWS` (inertial ENU
metres, heading rad, estimator states); the last axis is the UAV in **slot order**, leading
axes are free (a Monte Carlo batch is ``(7, B, n)``). The discrete part of the controller —
continuous-bearing reference, adaptation gate, loiter phase — lives in :class:`LoopMode` and
is advanced once per integration step by :func:`advance_mode`, never inside RK4 stages.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from sim_core.adaptive import commanded_air_velocity, reference_model_rates, update_law_rates
from sim_core.angles import unwrap_to, wrap
from sim_core.guidance import MIN_RANGE_M
from sim_core.heading import LOITER, TRACK, heading_rate_command, phase_rate_command
from sim_core.kinematics import airspeed_command, track_position
from sim_core.spacing import chain_speeds, continuous_ring_bearings, ring_speeds

__all__ = [
    "STATE_ROWS",
    "LoopMode",
    "LoopOutputs",
    "LoopParams",
    "advance_mode",
    "closed_loop_rates",
    "initial_mode",
    "loop_params",
]

F64 = NDArray[np.float64]
STATE_ROWS = ("x_m", "y_m", "heading_rad", "phx", "phy", "rp_m", "thp_rad")
"""Rows of the state array: inertial position, heading, estimator (unconstrained ph, reference model)."""
SpacingSpeeds = Callable[[float, NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]
"""(t s, own continuous bearing rad, own r^2 m^2) -> spacing-law speed v_i m/s, shapes (*batch, n)."""
DIFF_STEP_S = 1e-4
"""Step of the central directional difference for psi_c_dot (CONTROL_SPEC §7 step 3)."""


@dataclass(frozen=True)
class LoopParams:
    """Gains, limits and environment of one mission (SI units; angles rad)."""

    radius_m: float
    nominal_mps: float
    delta_max_mps: float
    airspeed_min_mps: float
    airspeed_max_mps: float
    turn_rate_max_radps: float
    heading_gain_per_s: float
    architecture: Literal["chain", "ring"]
    spacing_rad: float
    target_position_m: tuple[float | F64, float | F64] = (0.0, 0.0)
    """Target position at mission time 0 (m); per-vehicle arrays (K,) allowed (onboard tracks)."""
    target_velocity_mps: tuple[float | F64, float | F64] = (0.0, 0.0)
    wind_mps: tuple[float, float] = (0.0, 0.0)
    adaptive: bool = False
    bound_mps: float = 6.0
    gamma: float = 0.01
    kappa: float = 0.1
    mu_th_m2: float = 90000.0
    capture_tolerance_rad: float = math.radians(1.0)
    heading_capture: Literal["saturated", "loiter"] = "saturated"


def loop_params(source: object, **overrides: object) -> LoopParams:
    """The loop parameters read from ``source``, an object with :class:`LoopParams`' field names
    as attributes (the contract's ``protocol.control.ControlParams``: what an agent's controller
    is assigned), with ``overrides`` (e.g. ``spacing_rad``) replacing or adding fields.

    Attributes of ``source`` that are no LoopParams field (e.g. ``n_uavs``) are ignored;
    sim_core never imports the contract, it reads it by name (DESIGN §2).
    """
    names = LoopParams.__dataclass_fields__
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise TypeError(f"not LoopParams fields: {', '.join(unknown)}")
    values = {n: getattr(source, n) for n in names if n not in overrides and hasattr(source, n)}
    return LoopParams(**{**values, **overrides})


@dataclass(frozen=True)
class LoopMode:
    """Discrete controller state, shape ``(*batch, n)`` each; constant during one step."""

    theta_ref_rad: F64
    """Continuous bearing at the start of the step (§9.2 bookkeeping)."""
    adapting: NDArray[np.bool_]
    """Adaptation running (heading captured, §7 step 1-2)."""
    loiter_phase: NDArray[np.int8]
    """LOITER or TRACK (§6 explicit capture); TRACK when heading_capture is 'saturated'."""
    loiter_sign: F64
    """sign(psi_e0) for the loiter turn."""


@dataclass(frozen=True)
class LoopOutputs:
    """Commands and signals at one evaluation, each ``(*batch, n)``."""

    airspeed_mps: F64
    turn_rate_radps: F64
    spacing_speed_mps: F64
    range_m: F64
    bearing_rad: F64
    heading_cmd_rad: F64
    estimate_x_mps: F64
    estimate_y_mps: F64
    airspeed_clipped: NDArray[np.bool_]


def _spacing(theta: F64, r2: F64, p: LoopParams) -> F64:
    if p.architecture == "ring":
        return ring_speeds(theta, r2, radius_m=p.radius_m, nominal_mps=p.nominal_mps, delta_max_mps=p.delta_max_mps)
    return chain_speeds(
        theta,
        r2,
        radius_m=p.radius_m,
        nominal_mps=p.nominal_mps,
        delta_max_mps=p.delta_max_mps,
        spacing_rad=p.spacing_rad,
    )


def _geometry(t: float, xs: F64, ys: F64, mode: LoopMode, p: LoopParams) -> tuple[F64, F64, F64, F64, F64]:
    tx, ty = track_position(t, position_m=p.target_position_m, velocity_mps=p.target_velocity_mps)
    rx = xs - tx
    ry = ys - ty
    r2 = np.maximum(rx * rx + ry * ry, MIN_RANGE_M**2)
    theta = unwrap_to(np.arctan2(ry, rx), mode.theta_ref_rad)
    return rx, ry, r2, np.sqrt(r2), theta


def _adaptive_command(
    t: float, y: F64, mode: LoopMode, p: LoopParams, speeds: SpacingSpeeds | None = None
) -> tuple[F64, F64, F64, F64, F64, F64, F64, F64, F64, F64]:
    """N (§7) at (t, y); returns N, estimates, v, geometry used by the update laws."""
    rx, ry, r2, r, theta = _geometry(t, y[0], y[1], mode, p)
    v = _spacing(theta, r2, p) if speeds is None else speeds(t, theta, r2)
    on = mode.adapting
    txh = np.where(on, p.bound_mps * np.tanh(y[3]), 0.0)
    tyh = np.where(on, p.bound_mps * np.tanh(y[4]), 0.0)
    # before capture: e_r = e_th = 0 so v_s = 0 and N = f (§7 step 1)
    rp = np.where(on, y[5], r)
    thp = np.where(on, y[6], theta)
    nx, ny = commanded_air_velocity(rx, ry, rp, thp, theta, txh, tyh, radius_m=p.radius_m, speed_mps=v, kappa=p.kappa)
    return nx, ny, txh, tyh, v, r, theta, rp, thp, r2


def state_rows(p: LoopParams) -> int:
    """Rows of the state array: 3 (x, y, heading) without adaptation, 7 with the estimator."""
    return len(STATE_ROWS) if p.adaptive else 3


def _cos_sin(psi: F64) -> tuple[F64, F64]:
    """cos and sin through the half-angle tangent: one vectorised tan instead of two slow libm calls."""
    t = np.tan(0.5 * psi)
    t2 = t * t
    inv = 1.0 / (1.0 + t2)
    return (1.0 - t2) * inv, 2.0 * t * inv


def closed_loop_rates(
    t: float, y: F64, mode: LoopMode, p: LoopParams, speeds: SpacingSpeeds | None = None
) -> tuple[F64, LoopOutputs]:
    """Time derivative of the state array and the commands at (t, y) (CONTROL_SPEC §2–§9).

    ``speeds`` replaces the fleet-wide spacing law: an onboard controller passes a function
    of (t, own bearing, own r^2) built from its *own* neighbour views (:mod:`sim_core.onboard`),
    so the same laws run with local information only.
    """
    psi = y[2]
    cpsi, spsi = _cos_sin(psi)
    dy = np.empty_like(y)
    if not p.adaptive:
        rx, ry, r2, r, theta = _geometry(t, y[0], y[1], mode, p)
        v = _spacing(theta, r2, p) if speeds is None else speeds(t, theta, r2)
        u1, clipped = airspeed_command(v, airspeed_min_mps=p.airspeed_min_mps, airspeed_max_mps=p.airspeed_max_mps)
        rd = p.radius_m
        # direction of f (§3-§4): psi_d = theta - phi + pi, phi = 2 atan(rd/r)
        psi_c = theta - 2.0 * np.arctan(rd / r) + math.pi
        dy[0] = u1 * cpsi + p.wind_mps[0]
        dy[1] = u1 * spsi + p.wind_mps[1]
        vx = dy[0] - p.target_velocity_mps[0]
        vy = dy[1] - p.target_velocity_mps[1]
        # exact general psi_d_dot (§4): thetadot + 2 rd rdot/(r^2 + rd^2)
        psi_c_dot = ((rx * vy - ry * vx) + (rx * vx + ry * vy) * (2.0 * rd * r / (r2 + rd * rd))) / r2
        txh = tyh = np.zeros_like(r)
    else:
        nx, ny, txh, tyh, v, r, theta, rp, thp, _ = _adaptive_command(t, y, mode, p, speeds)
        n_abs = np.hypot(nx, ny)
        u1, clipped = airspeed_command(n_abs, airspeed_min_mps=p.airspeed_min_mps, airspeed_max_mps=p.airspeed_max_mps)
        psi_c = np.arctan2(ny, nx)
        dy[0] = u1 * cpsi + p.wind_mps[0]
        dy[1] = u1 * spsi + p.wind_mps[1]
        on = mode.adapting
        e_r = r - rp
        e_th = wrap(theta - thp)
        phx_dot, phy_dot = update_law_rates(e_r, e_th, theta, r, gamma=p.gamma, mu_th_m2=p.mu_th_m2)
        rp_dot, thp_dot = reference_model_rates(rp, radius_m=p.radius_m, speed_mps=v)
        dy[3] = np.where(on, phx_dot, 0.0)
        dy[4] = np.where(on, phy_dot, 0.0)
        dy[5] = np.where(on, rp_dot, 0.0)
        dy[6] = np.where(on, thp_dot, 0.0)
        # psi_c_dot by central directional difference along the state derivative (§7 step 3)
        h = DIFF_STEP_S
        nxp, nyp = _adaptive_command(t + h, y + h * dy, mode, p, speeds)[:2]
        nxm, nym = _adaptive_command(t - h, y - h * dy, mode, p, speeds)[:2]
        ndx, ndy = (nxp - nxm) / (2 * h), (nyp - nym) / (2 * h)
        psi_c_dot = (nx * ndy - ny * ndx) / np.maximum(n_abs * n_abs, 1e-12)
    gains = {"gain_per_s": p.heading_gain_per_s, "turn_rate_max_radps": p.turn_rate_max_radps}
    if p.heading_capture == "loiter":
        u2 = phase_rate_command(psi, psi_c, psi_c_dot, mode.loiter_phase, mode.loiter_sign, **gains)
    else:
        u2 = heading_rate_command(psi, psi_c, psi_c_dot, **gains)
    dy[2] = u2
    out = LoopOutputs(
        airspeed_mps=u1,
        turn_rate_radps=u2,
        spacing_speed_mps=v,
        range_m=r,
        bearing_rad=theta,
        heading_cmd_rad=psi_c,
        estimate_x_mps=txh,
        estimate_y_mps=tyh,
        airspeed_clipped=clipped,
    )
    return dy, out


def initial_mode(t: float, y: F64, p: LoopParams) -> LoopMode:
    """Mode at the start: continuous bearings (§9.2), adaptation off, loiter phase from psi_e0."""
    if y.shape[0] != state_rows(p):
        raise ValueError(f"state must have {state_rows(p)} rows for this mission, got {y.shape[0]}")
    tx, ty = track_position(t, position_m=p.target_position_m, velocity_mps=p.target_velocity_mps)
    theta = np.arctan2(y[1] - ty, y[0] - tx)
    ref = continuous_ring_bearings(theta) if p.architecture == "ring" else theta
    shape = theta.shape
    mode = LoopMode(
        theta_ref_rad=ref,
        adapting=np.zeros(shape, dtype=bool),
        loiter_phase=np.full(shape, TRACK, dtype=np.int8),
        loiter_sign=np.zeros(shape),
    )
    if p.heading_capture == "loiter":
        _, out = closed_loop_rates(t, y, mode, p)
        pe = wrap(y[2] - out.heading_cmd_rad)
        sign = np.sign(pe)
        mode = replace(mode, loiter_sign=sign, loiter_phase=np.where(sign == 0, TRACK, LOITER).astype(np.int8))
    return mode


def advance_mode(y: F64, mode: LoopMode, out: LoopOutputs, p: LoopParams) -> tuple[F64, LoopMode, bool]:
    """Discrete update at a step boundary, from the outputs evaluated at (t, y).

    Keeps bearings continuous, ends loiter phases whose heading error changed sign (§6), and
    starts adaptation where the heading is captured (|psi - psi_c| < tolerance, §7 steps 1–2),
    resetting r_p = r, theta_p = theta, ph = 0. Returns (y, mode, changed): when ``changed``
    the outputs must be re-evaluated because the controller switched.
    """
    changed = False
    psi_e = wrap(y[2] - out.heading_cmd_rad)
    phase = mode.loiter_phase
    if p.heading_capture == "loiter":
        crossed = (phase == LOITER) & (psi_e * mode.loiter_sign <= 0.0)
        if crossed.any():
            phase = np.where(crossed, TRACK, phase).astype(np.int8)
            changed = True
    adapting = mode.adapting
    if p.adaptive:
        start = ~adapting & (np.abs(psi_e) < p.capture_tolerance_rad) & (phase == TRACK)
        if start.any():
            y = y.copy()
            y[3] = np.where(start, 0.0, y[3])
            y[4] = np.where(start, 0.0, y[4])
            y[5] = np.where(start, out.range_m, y[5])
            y[6] = np.where(start, out.bearing_rad, y[6])
            adapting = adapting | start
            changed = True
    return y, LoopMode(out.bearing_rad, adapting, phase, mode.loiter_sign), changed


def wrap_heading_state(y: F64) -> F64:
    """Keep headings in (-pi, pi] between steps, elementwise (the plant is 2 pi-invariant).

    Only entries outside the interval change, so the result for one UAV never depends on
    the others (batch invariance).
    """
    psi = y[2]
    out = (psi > math.pi) | (psi <= -math.pi)
    if out.any():
        y = y.copy()
        y[2] = np.where(out, wrap(psi), psi)
    return y
