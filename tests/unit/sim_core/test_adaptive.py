"""CONTROL_SPEC §7: projection, the reference model, and the Lyapunov function of the adaptive loop."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest

from protocol.mission import MissionSpec
from sim_core.adaptive import commanded_air_velocity, error_bounds, estimate, reference_model_rates
from sim_core.angles import wrap
from sim_core.closed_loop import LoopMode, LoopParams, advance_mode, closed_loop_rates, initial_mode
from sim_core.guidance import guidance_velocity
from sim_core.integrators import rk4_step
from skyring.offline import spec_initial_state, spec_loop_params

RD = 300.0


def test_projection_keeps_estimates_inside_the_box() -> None:
    ph = np.linspace(-50, 50, 1001)
    tx, ty = estimate(ph, -ph, bound_mps=6.0)
    assert np.all(np.abs(tx) <= 6.0) and np.all(np.abs(ty) <= 6.0)
    assert float(estimate(np.arctanh(5 / 6), 0.0, bound_mps=6.0)[0]) == pytest.approx(5.0)


def test_command_reduces_to_field_without_errors_or_estimates() -> None:
    x, y = np.array([800.0, -200.0]), np.array([300.0, -900.0])
    r, th = np.hypot(x, y), np.arctan2(y, x)
    nx, ny = commanded_air_velocity(x, y, r, th, th, 0.0, 0.0, radius_m=RD, speed_mps=20.0, kappa=0.1)
    fx, fy = guidance_velocity(x, y, radius_m=RD, speed_mps=20.0)
    assert np.allclose([nx, ny], [fx, fy], atol=1e-12)


def test_reference_model_is_the_ideal_field_ccw() -> None:
    rp_dot, thp_dot = reference_model_rates(np.array([RD, 900.0]), radius_m=RD, speed_mps=20.0)
    assert rp_dot[0] == 0.0 and thp_dot[0] == pytest.approx(20.0 / RD)
    assert rp_dot[1] < 0 and thp_dot[1] > 0  # E13: + sign


def _lyapunov(
    y: np.ndarray, out_r: np.ndarray, out_th: np.ndarray, p: LoopParams, t_true: tuple[float, float]
) -> float:
    """V of (S-32, corrected) for one UAV; ph* from the true T."""
    e_r = out_r[0] - y[5, 0]
    e_th = float(wrap(out_th[0] - y[6, 0]))
    v = 0.5 * e_r**2 + 0.5 * p.mu_th_m2 * e_th**2
    for ph, tj in ((y[3, 0], t_true[0]), (y[4, 0], t_true[1])):
        ph_star = math.atanh(tj / p.bound_mps)
        c = abs(math.log(math.cosh(ph_star)) - ph_star * math.tanh(ph_star))
        v += (p.bound_mps / p.gamma) * (math.log(math.cosh(ph)) - ph * math.tanh(ph_star) + c)
    return v


def test_lyapunov_function_decreases_and_error_bound_holds() -> None:
    """Single UAV, target (5, 0) m/s, wind (0, 3) m/s, T* = 6: after capture V(t) <= V(capture)."""
    spec = MissionSpec.model_validate(
        {
            "uavs": [{"id": "u", "position_m": [-600.0, 400.0], "heading_rad": 0.0}],
            "target": {"position_m": [0, 0], "velocity_mps": [5, 0]},
            "wind_mps": [0, 3],
            "adaptive": {"enabled": True, "bound_mps": 6.0, "gamma": 0.01, "kappa": 0.1},
        }
    )
    p = spec_loop_params(spec)
    s0 = spec_initial_state(spec)
    y = np.zeros((7, 1))
    y[0], y[1], y[2] = s0[:, 0], s0[:, 1], s0[:, 2]
    mode: LoopMode = initial_mode(0.0, y, p)
    dt, t = 0.05, 0.0
    k1, out = closed_loop_rates(t, y, mode, p)
    vs: list[float] = []
    e_r_max = 0.0
    t_true = spec.lumped_unknown_mps()
    for k in range(20_000):
        y, mode, changed = advance_mode(y, mode, out, p)
        if changed:
            k1, out = closed_loop_rates(t, y, mode, p)
        if mode.adapting[0]:
            vs.append(_lyapunov(y, out.range_m, out.bearing_rad, p, t_true))
            e_r_max = max(e_r_max, abs(out.range_m[0] - y[5, 0]))
        y = rk4_step(partial(lambda m, tt, yy: closed_loop_rates(tt, yy, m, p), mode), t, y, dt, k1)
        t = (k + 1) * dt
        k1, out = closed_loop_rates(t, y, mode, p)
    v = np.array(vs)
    assert v.size > 19_000  # captured within the first seconds
    assert np.max(v - v[0]) <= 1e-3 * v[0]  # non-increasing up to the decaying capture residual
    assert v[-1] < 0.05 * v[0]
    bound_r, _ = error_bounds(bound_mps=6.0, gamma=0.01, mu_th_m2=p.mu_th_m2, lumped_unknown_mps=t_true)
    assert bound_r == pytest.approx(25.4, abs=0.1)  # §12 (d)
    assert error_bounds(bound_mps=6.0, gamma=0.01, mu_th_m2=p.mu_th_m2)[0] > bound_r  # the 2 ln2 T*/gamma bound
    assert e_r_max < bound_r
    assert out.estimate_x_mps[0] == pytest.approx(5.0, abs=0.01)
    assert out.estimate_y_mps[0] == pytest.approx(-3.0, abs=0.01)
    assert abs(out.range_m[0] - RD) < 1e-3
