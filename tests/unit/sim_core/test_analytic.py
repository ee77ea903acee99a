"""CONTROL_SPEC §5 and §12 (a): the analytic solution against numeric integration."""

import math

import numpy as np
import pytest

from protocol.presets import load_preset
from sim_core.analytic import radius_after_sweep, sweep_at_time, time_after_sweep, time_to_radius_band
from sim_core.guidance import guidance_velocity
from sim_core.integrators import rk4_step
from skyring.offline import simulate_spec

RD, V = 300.0, 20.0
R0 = math.hypot(800, 800)


def _ideal_field_run(dt: float, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    def rates(t: float, y: np.ndarray) -> tuple[np.ndarray, None]:
        return np.array(guidance_velocity(y[0], y[1], radius_m=RD, speed_mps=V)), None

    y = np.array([800.0, 800.0])
    n = round(t_end / dt)
    out = np.empty((n + 1, 2))
    out[0] = y
    for k in range(n):
        y = rk4_step(rates, k * dt, y, dt)
        out[k + 1] = y
    return np.arange(n + 1) * dt, out


def test_ideal_field_matches_r_of_theta_and_theta_of_t() -> None:
    t, xy = _ideal_field_run(0.01, 400.0)
    r = np.hypot(xy[:, 0], xy[:, 1])
    dth = np.unwrap(np.arctan2(xy[:, 1], xy[:, 0])) - math.atan2(800, 800)
    assert np.max(np.abs(r - radius_after_sweep(dth, r0_m=R0, radius_m=RD))) < 1e-6
    assert np.max(np.abs(dth - sweep_at_time(t, r0_m=R0, radius_m=RD, speed_mps=V))) < 1e-9


def test_time_of_sweep_is_inverse_of_newton() -> None:
    d = np.linspace(0, 20, 201)
    t = time_after_sweep(d, r0_m=R0, radius_m=RD, speed_mps=V)
    assert np.all(np.diff(t) > 0)
    assert np.allclose(sweep_at_time(t, r0_m=R0, radius_m=RD, speed_mps=V), d, atol=1e-12)


@pytest.mark.parametrize(
    ("eps", "t_ref", "deg_ref"), [(100, 57.6, 80), (10, 94.6, 204), (1, 129.35, 335), (0.1, 163.9, 467)]
)
def test_section5_example_times(eps: float, t_ref: float, deg_ref: float) -> None:
    t = time_to_radius_band(eps, r0_m=R0, radius_m=RD, speed_mps=V)
    assert t == pytest.approx(t_ref, abs=0.06)
    assert math.degrees(float(sweep_at_time(t, r0_m=R0, radius_m=RD, speed_mps=V))) == pytest.approx(deg_ref, abs=1)
    assert abs(
        float(radius_after_sweep(sweep_at_time(t, r0_m=R0, radius_m=RD, speed_mps=V), r0_m=R0, radius_m=RD)) - RD
    ) == pytest.approx(eps, rel=1e-9)


def test_unicycle_with_feed_forward_matches_analytic() -> None:
    """§12 (a): unicycle with u2 = psi_d_dot (+ k feedback), started on the field, dt = 0.01."""
    spec = load_preset("single-uav-800")
    res = simulate_spec(spec, duration_s=300.0, dt_s=0.01)
    s = res.series
    assert s is not None
    r = s.range_m[:, 0]
    dth = np.unwrap(s.bearing_rad[:, 0]) - s.bearing_rad[0, 0]
    assert np.max(np.abs(r - radius_after_sweep(dth, r0_m=R0, radius_m=RD))) < 1e-6
    assert np.max(np.abs(dth - sweep_at_time(s.t_s, r0_m=R0, radius_m=RD, speed_mps=V))) < 1e-6
    assert res.metrics[0].radius_settle_s == pytest.approx(129.35, abs=0.02)
    late = s.t_s > 250
    assert np.max(np.abs(s.turn_rate_radps[late])) == pytest.approx(V / RD, rel=1e-4)
