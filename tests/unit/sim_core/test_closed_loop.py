"""The vectorised closed loop vs the per-UAV loop, and batch invariance (STYLE: any batch shape)."""

import json
import math

import numpy as np
import pytest

from protocol.mission import MissionSpec
from protocol.presets import load_preset, preset_names
from sim_core.closed_loop import closed_loop_rates, initial_mode, state_rows
from sim_core.scalar_loop import scalar_rates
from skyring.offline import simulate_spec, spec_draw_initial_states, spec_initial_state, spec_loop_params


@pytest.mark.parametrize("name", preset_names())
def test_scalar_and_numpy_paths_agree(name: str) -> None:
    spec = load_preset(name)
    a = simulate_spec(spec, duration_s=80.0, dt_s=0.05, backend="numpy")
    b = simulate_spec(spec, duration_s=80.0, dt_s=0.05, backend="scalar")
    assert a.backend == "numpy" and b.backend == "scalar"
    assert np.max(np.abs(a.final_state - b.final_state)) < 1e-9
    sa, sb = a.series, b.series
    assert sa is not None and sb is not None
    assert np.max(np.abs(sa.airspeed_mps - sb.airspeed_mps)) < 1e-9
    assert np.max(np.abs(sa.turn_rate_radps - sb.turn_rate_radps)) < 1e-9


@pytest.mark.parametrize("name", ["paper-4uav-ring", "paper-4uav-chain", "paper-2uav-moving"])
def test_rates_agree_at_random_states(name: str) -> None:
    spec = load_preset(name)
    p = spec_loop_params(spec)
    rng = np.random.default_rng(5)
    for _ in range(20):
        y = np.zeros((state_rows(p), spec.n_uavs))
        y[0:2] = rng.uniform(-1500, 1500, (2, spec.n_uavs))
        y[2] = rng.uniform(-math.pi, math.pi, spec.n_uavs)
        if p.adaptive:
            y[3:5] = rng.normal(0, 0.5, (2, spec.n_uavs))
            y[5] = rng.uniform(200, 1500, spec.n_uavs)
            y[6] = rng.uniform(-4, 4, spec.n_uavs)
        mode = initial_mode(3.0, y, p)
        mode = type(mode)(mode.theta_ref_rad, rng.random(spec.n_uavs) < 0.5, mode.loiter_phase, mode.loiter_sign)
        dv, ov = closed_loop_rates(3.0, y, mode, p)
        ds, os_ = scalar_rates(3.0, y, mode, p)
        assert np.allclose(dv, ds, rtol=1e-11, atol=1e-11)
        assert np.allclose(ov.airspeed_mps, os_.airspeed_mps, rtol=1e-12)


@pytest.mark.parametrize("name", ["paper-4uav-ring", "paper-4uav-chain", "paper-2uav-moving"])
def test_batch_equals_separate_runs(name: str) -> None:
    spec = load_preset(name)
    states = spec_draw_initial_states(spec, 5, seed=7)
    batch = simulate_spec(spec, duration_s=60.0, dt_s=0.05, initial_states=states, record=False)
    assert batch.final_state.shape == (7 if spec.adaptive.enabled else 3, 5, spec.n_uavs)
    for b in range(5):
        one = simulate_spec(spec, duration_s=60.0, dt_s=0.05, initial_states=states[b], record=False, backend="numpy")
        assert np.max(np.abs(batch.final_state[:, b] - one.final_state)) < 1e-12
        assert batch.metrics[b] == one.metrics[0]


def test_monte_carlo_run_zero_is_the_spec() -> None:
    spec = load_preset("paper-4uav-ring")
    st = spec_draw_initial_states(spec, 3, seed=1)
    assert np.array_equal(st[0], spec_initial_state(spec))
    r = np.hypot(st[1:, :, 0], st[1:, :, 1])
    ranges = np.hypot(*np.array([u.position_m for u in spec.uavs]).T)
    assert np.all(r >= 0.5 * ranges.min() - 1e-9) and np.all(r <= 1.5 * ranges.max() + 1e-9)
    # ccw ordering: each run's slots are sorted by its own initial bearing
    b = np.mod(np.arctan2(st[1:, :, 1], st[1:, :, 0]), 2 * math.pi)
    assert np.all(np.diff(b, axis=-1) >= 0)


def test_ring_gaps_sum_to_two_pi_at_every_step() -> None:
    d = json.loads(load_preset("paper-4uav-ring").model_dump_json())
    d["ordering"] = "as_listed"  # the seed's numbering: the failure mode of re-wrapping
    res = simulate_spec(MissionSpec.model_validate(d), duration_s=300.0, dt_s=0.05)
    assert res.series is not None
    from sim_core.spacing import ring_gaps

    g = ring_gaps(res.series.bearing_rad)
    assert np.max(np.abs(g.sum(axis=-1) - 2 * math.pi)) < 1e-9


def test_rejects_bad_arguments() -> None:
    spec = load_preset("single-uav-800")
    with pytest.raises(ValueError, match="dt_s"):
        simulate_spec(spec, duration_s=10, dt_s=float("nan"))
    with pytest.raises(ValueError, match="duration_s"):
        simulate_spec(spec, duration_s=-1)
    with pytest.raises(ValueError, match="initial_states"):
        simulate_spec(spec, duration_s=10, initial_states=np.zeros((2, 3)))
