"""sim_core.onboard: the laws from local information equal the fleet laws (CONTROL_SPEC §9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.presets import load_preset
from sim_core.closed_loop import initial_mode, state_rows
from sim_core.metrics import settle_time, spacing_errors
from sim_core.onboard import LocalSpacing, Track, initial_gaps, onboard_tick
from sim_core.spacing import chain_speeds, continuous_ring_bearings, ring_speeds
from skyring.offline import simulate_spec, spec_initial_state, spec_loop_params


def _views(xs: np.ndarray, ys: np.ndarray, vx: np.ndarray, vy: np.ndarray, idx: np.ndarray, t: float) -> Track:
    return Track(xs[idx].copy(), ys[idx].copy(), vx[idx].copy(), vy[idx].copy(), np.full(idx.shape, t))


def _spacing(arch: str, p, xs, ys, vx, vy, t, gaps=None):  # type: ignore[no-untyped-def]
    n = xs.shape[0]
    idx = np.arange(n)
    if arch == "chain":
        active = idx < n - 1
        return LocalSpacing(p, "chain", active=active, ahead=_views(xs, ys, vx, vy, np.minimum(idx + 1, n - 1), t))
    prev, nxt = (idx - 1) % n, (idx + 1) % n
    return LocalSpacing(
        p,
        "ring",
        active=np.ones(n, bool),
        prev=_views(xs, ys, vx, vy, prev, t),
        nxt=_views(xs, ys, vx, vy, nxt, t),
        gap_prev_rad=None if gaps is None else gaps[0],
        gap_next_rad=None if gaps is None else gaps[1],
    )


@pytest.mark.parametrize("arch", ["chain", "ring"])
def test_local_speeds_equal_fleet_law(arch: str) -> None:
    rng = np.random.default_rng(0)
    n = 6
    b = np.sort(rng.uniform(0, 2 * math.pi, n))
    r = rng.uniform(250, 1500, n)
    xs, ys = r * np.cos(b), r * np.sin(b)
    spec = load_preset("paper-4uav-ring" if arch == "ring" else "paper-4uav-chain")
    p = spec_loop_params(spec)
    p = type(p)(**{**p.__dict__, "spacing_rad": 2 * math.pi / n})
    theta = continuous_ring_bearings(np.arctan2(ys, xs))
    r2 = r**2
    g_prev = theta - np.r_[theta[-1] - 2 * math.pi, theta[:-1]]
    g_next = np.r_[theta[1:], theta[0] + 2 * math.pi] - theta
    zeros = np.zeros(n)
    sp = _spacing(arch, p, xs, ys, zeros, zeros, 0.0, gaps=(g_prev, g_next) if arch == "ring" else None)
    local = sp(0.0, theta, r2)
    if arch == "chain":
        fleet = chain_speeds(
            theta, r2, radius_m=300.0, nominal_mps=20.0, delta_max_mps=5.0, spacing_rad=2 * math.pi / n
        )
    else:
        fleet = ring_speeds(theta, r2, radius_m=300.0, nominal_mps=20.0, delta_max_mps=5.0)
        assert initial_gaps(np.array([-0.5]))[0] == pytest.approx(2 * math.pi - 0.5)
    assert np.allclose(local, fleet, atol=1e-12)


def test_constant_velocity_prediction() -> None:
    tr = Track(np.array([10.0]), np.array([0.0]), np.array([2.0]), np.array([-1.0]), np.array([5.0]))
    x, y = tr.position_at(7.5)
    assert (float(x[0]), float(y[0])) == (15.0, -2.5)


@pytest.mark.parametrize(
    ("name", "radius_ref", "spacing_ref"), [("paper-4uav-ring", 125.1, 256.8), ("paper-4uav-chain", 138.0, 499.7)]
)
def test_ideal_communication_reproduces_offline_settle_times(name: str, radius_ref: float, spacing_ref: float) -> None:
    """Each vehicle sees its neighbours' true states every 0.05 s tick; zero-order hold at 20 Hz."""
    spec = load_preset(name)
    p = spec_loop_params(spec)
    s0 = spec_initial_state(spec)
    y = np.zeros((state_rows(p), spec.n_uavs))
    y[0], y[1], y[2] = s0[:, 0], s0[:, 1], s0[:, 2]
    mode = initial_mode(0.0, y, p)
    dt = 0.05
    theta0 = continuous_ring_bearings(np.arctan2(y[1], y[0]))
    gaps = (theta0 - np.r_[theta0[-1] - 2 * math.pi, theta0[:-1]], np.r_[theta0[1:], theta0[0] + 2 * math.pi] - theta0)
    ts, rs, ths = [], [], []
    sp: LocalSpacing | None = None
    u1 = np.full(spec.n_uavs, p.nominal_mps)
    for k in range(int(800 / dt)):
        t = k * dt
        vx, vy = u1 * np.cos(y[2]), u1 * np.sin(y[2])  # ground velocity under the last command
        new = _spacing(spec.architecture, p, y[0], y[1], vx, vy, t, gaps=gaps)
        if sp is not None and spec.architecture == "ring":
            new.gap_prev_rad, new.gap_next_rad = sp.gap_prev_rad, sp.gap_next_rad
        sp = new
        y, mode, last = onboard_tick(t, y, mode, p, sp, dt)
        u1 = last.airspeed_mps
        ts.append(t)
        rs.append(last.range_m)
        ths.append(last.bearing_rad)
    t_arr, r_arr = np.array(ts), np.array(rs)
    r_settle = settle_time(t_arr, np.all(np.abs(r_arr - 300.0) < 1.0, axis=1))
    err = np.abs(spacing_errors(np.array(ths), architecture=spec.architecture)).max(axis=1)
    s_settle = settle_time(t_arr, err < math.radians(1.0))
    offline = simulate_spec(spec, duration_s=800.0, dt_s=dt, record=False).metrics[0]
    assert r_settle is not None and s_settle is not None
    assert offline.radius_settle_s == pytest.approx(radius_ref, abs=1.0)
    # zero-order hold at 20 Hz instead of a continuous controller: within 2 %
    assert r_settle == pytest.approx(radius_ref, rel=0.02)
    assert s_settle == pytest.approx(spacing_ref, rel=0.02)
