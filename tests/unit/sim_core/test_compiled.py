"""The compiled closed-loop kernel (sim_core.kernel via simulate(backend="numba")) against the
numpy path, the backend choice, chunked runs, and the block update of the metrics."""

from __future__ import annotations

import importlib.util
import math
from dataclasses import replace

import numpy as np
import pytest

import sim_core.compiled as compiled
import sim_core.simulate as simulate_mod
from protocol.presets import load_preset
from sim_core.metrics import MetricsAccumulator
from sim_core.simulate import COMPILED_PATH_MAX_N, choose_backend, simulate
from skyring.offline import simulate_spec, spec_draw_initial_states, spec_initial_state, spec_loop_params

needs_numba = pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba is not installed")

SERIES = tuple(simulate_mod.TimeSeries.__dataclass_fields__)


def _max_diff(a: simulate_mod.SimResult, b: simulate_mod.SimResult) -> float:
    assert a.series is not None and b.series is not None
    diffs = [float(np.max(np.abs(getattr(a.series, k) - getattr(b.series, k)), initial=0.0)) for k in SERIES]
    return max([*diffs, float(np.max(np.abs(a.final_state - b.final_state)))])


def _close_metrics(a: simulate_mod.SimResult, b: simulate_mod.SimResult) -> None:
    for ma, mb in zip(a.metrics, b.metrics, strict=True):
        assert ma.radius_settle_s == mb.radius_settle_s and ma.spacing_settle_s == mb.spacing_settle_s
        assert ma.constraint_violations == mb.constraint_violations
        assert ma.final_radius_error_max_m == pytest.approx(mb.final_radius_error_max_m, abs=1e-9)
        assert ma.min_separation_m == pytest.approx(mb.min_separation_m, abs=1e-9)
        assert ma.final_gaps_deg == pytest.approx(mb.final_gaps_deg, abs=1e-9)
        assert ma.airspeed_range_mps == pytest.approx(mb.airspeed_range_mps, abs=1e-9)


@needs_numba
@pytest.mark.parametrize(
    ("name", "duration_s"), [("paper-4uav-ring", 60.0), ("paper-4uav-chain", 60.0), ("paper-2uav-moving", 150.0)]
)
def test_kernel_matches_numpy_path(name: str, duration_s: float) -> None:
    spec = load_preset(name)
    a = simulate_spec(spec, duration_s=duration_s, dt_s=0.05, backend="numpy")
    b = simulate_spec(spec, duration_s=duration_s, dt_s=0.05, backend="numba")
    assert a.backend == "numpy" and b.backend == "numba"
    assert _max_diff(a, b) < 1e-9
    _close_metrics(a, b)
    for field in a.final_outputs.__dataclass_fields__:
        assert np.allclose(getattr(a.final_outputs, field), getattr(b.final_outputs, field), rtol=0, atol=1e-9)
    if spec.adaptive.enabled:  # the estimator ran: the adaptive branch of the kernel is covered
        assert b.series is not None and np.abs(b.series.estimate_x_mps[-1]).max() > 0.1


@needs_numba
def test_loiter_capture_matches_numpy_path() -> None:
    spec = load_preset("paper-2uav-moving")
    p = replace(spec_loop_params(spec), heading_capture="loiter")
    s0 = spec_initial_state(spec)
    s0[:, 2] += 2.5  # far off the field direction: the loiter phase lasts several seconds
    a = simulate(p, s0, duration_s=60.0, backend="numpy")
    b = simulate(p, s0, duration_s=60.0, backend="numba")
    assert _max_diff(a, b) < 1e-9
    assert a.series is not None and np.abs(a.series.turn_rate_radps[1:20]).min() == pytest.approx(p.turn_rate_max_radps)


@needs_numba
@pytest.mark.parametrize("name", ["paper-4uav-ring", "paper-2uav-moving"])
def test_batched_kernel_matches_numpy_batch(name: str) -> None:
    spec = load_preset(name)
    states = spec_draw_initial_states(spec, 5, seed=3)
    a = simulate_spec(spec, duration_s=40.0, dt_s=0.05, initial_states=states, backend="numpy", record_every=4)
    b = simulate_spec(spec, duration_s=40.0, dt_s=0.05, initial_states=states, backend="numba", record_every=4)
    assert b.final_state.shape == a.final_state.shape
    assert _max_diff(a, b) < 1e-9
    _close_metrics(a, b)


@needs_numba
def test_chunked_run_equals_one_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = load_preset("paper-2uav-moving")
    one = simulate_spec(spec, duration_s=30.0, dt_s=0.05, backend="numba", record_every=3)
    monkeypatch.setattr(compiled, "CHUNK_SAMPLES", 14)  # 7 steps per kernel call
    fractions: list[float] = []
    many = simulate_spec(spec, duration_s=30.0, dt_s=0.05, backend="numba", record_every=3, progress=fractions.append)
    assert _max_diff(one, many) == 0.0
    assert one.metrics == many.metrics
    assert len(fractions) > 80 and fractions == sorted(fractions) and fractions[-1] == 1.0


@needs_numba
def test_auto_picks_the_kernel_for_small_unbatched_fleets() -> None:
    spec = load_preset("paper-4uav-ring")
    p = spec_loop_params(spec)
    assert simulate_spec(spec, duration_s=1.0).backend == "numba"
    assert choose_backend("auto", p, (), COMPILED_PATH_MAX_N) == "numba"
    assert choose_backend("auto", p, (), COMPILED_PATH_MAX_N + 1) == "numpy"
    assert choose_backend("auto", p, (8,), 4) == "numpy"  # Monte Carlo batches stay on numpy
    per_vehicle = replace(p, target_position_m=(np.zeros(4), np.zeros(4)))
    assert choose_backend("auto", per_vehicle, (), 4) == "scalar"
    with pytest.raises(ValueError, match="one scalar target track"):
        simulate(per_vehicle, spec_initial_state(spec), duration_s=1.0, backend="numba")


def test_without_numba_the_backend_is_refused_and_auto_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(simulate_mod, "numba_available", lambda: False)
    spec = load_preset("paper-4uav-ring")
    with pytest.raises(RuntimeError, match="needs the numba package"):
        simulate_spec(spec, duration_s=1.0, backend="numba")
    assert simulate_spec(spec, duration_s=1.0).backend == "scalar"
    with pytest.raises(ValueError, match="backend must be one of"):
        simulate_spec(spec, duration_s=1.0, backend="fortran")  # type: ignore[arg-type]


def test_metrics_block_update_equals_per_sample_updates() -> None:
    rng = np.random.default_rng(11)
    T, B, n = 700, 3, 4
    t = np.arange(T, dtype=np.float64) * 0.05
    x, y = rng.uniform(-900, 900, (2, T, B, n))
    r = 800.0 + rng.normal(0, 0.6, (T, B, n)) * np.linspace(40, 1, T)[:, None, None]
    th = np.sort(rng.uniform(0, 2 * math.pi, (T, B, n)), axis=-1)
    u1, u2 = rng.uniform(14, 26, (T, B, n)), rng.uniform(-0.31, 0.31, (T, B, n))
    clip = rng.random((T, B, n)) < 0.01
    kw = {"radius_m": 800.0, "architecture": "ring", "airspeed_limits_mps": (15.0, 25.0), "turn_rate_max_radps": 0.3}
    one, block = MetricsAccumulator((B,), n, **kw), MetricsAccumulator((B,), n, **kw)  # type: ignore[arg-type]
    for k in range(T):
        one.update(float(t[k]), x[k], y[k], r[k], th[k], u1[k], u2[k], clip[k])
    block.update(float(t[0]), x[0], y[0], r[0], th[0], u1[0], u2[0], clip[0])  # a pending sample first
    block.update_block(t[1:400], x[1:400], y[1:400], r[1:400], th[1:400], u1[1:400], u2[1:400], clip[1:400])
    block.update_block(t[400:], x[400:], y[400:], r[400:], th[400:], u1[400:], u2[400:], clip[400:])
    assert [one.result((b,)) for b in range(B)] == [block.result((b,)) for b in range(B)]
    assert one.result((0,)).constraint_violations > 0 and one.result((0,)).radius_settle_s is not None


# (n, architecture, wind m/s, adaptive, target velocity m/s, heading capture, airspeed limits m/s, dt s, mission s):
# every feature of the loop at n = 3..12, each factor on and off across the cases (issue 16 target 4)
FEATURE_CASES = [
    (3, "ring", (0.0, 0.0), False, (0.0, 0.0), "saturated", (10.0, 30.0), 0.05, 40.0),
    (3, "chain", (3.0, -2.0), True, (4.0, 1.0), "saturated", (10.0, 30.0), 0.05, 40.0),
    (5, "ring", (-2.5, 1.5), False, (3.0, -2.0), "saturated", (10.0, 30.0), 0.05, 40.0),
    (5, "chain", (0.0, 0.0), True, (0.0, 0.0), "loiter", (10.0, 30.0), 0.05, 40.0),
    (6, "ring", (2.0, 2.0), True, (0.0, 0.0), "saturated", (10.0, 30.0), 0.02, 30.0),
    (8, "chain", (1.0, -3.0), False, (0.0, 0.0), "saturated", (18.0, 22.0), 0.05, 40.0),
    (8, "ring", (0.0, 0.0), True, (-3.0, 2.0), "saturated", (10.0, 30.0), 0.05, 40.0),
    (10, "ring", (-1.5, -2.5), True, (2.0, 3.0), "loiter", (16.0, 24.0), 0.05, 40.0),
    (12, "ring", (3.0, 0.5), False, (0.0, 0.0), "saturated", (18.0, 22.0), 0.05, 40.0),
    (12, "chain", (0.0, 0.0), False, (-4.0, 0.0), "loiter", (10.0, 30.0), 0.05, 40.0),
]


def _feature_case(case: tuple, seed: int) -> tuple[simulate_mod.LoopParams, np.ndarray]:  # type: ignore[type-arg]
    n, arch, wind, adaptive, target_v, capture, (vmin, vmax), _, _ = case
    p = replace(
        spec_loop_params(load_preset("paper-4uav-ring")),
        architecture=arch,
        spacing_rad=2 * math.pi / n,
        wind_mps=wind,
        adaptive=adaptive,
        target_position_m=(150.0, -80.0),
        target_velocity_mps=target_v,
        heading_capture=capture,
        airspeed_min_mps=vmin,
        airspeed_max_mps=vmax,
    )
    rng = np.random.default_rng(seed)
    bearing = np.sort(rng.uniform(0.0, 2 * math.pi, n))  # slots in counter-clockwise order
    r = rng.uniform(150.0, 1500.0, n)  # inside and outside the 300 m circle
    s0 = np.stack([150.0 + r * np.cos(bearing), -80.0 + r * np.sin(bearing), rng.uniform(-math.pi, math.pi, n)], -1)
    return p, s0


@needs_numba
@pytest.mark.parametrize("case", FEATURE_CASES, ids=lambda c: f"n{c[0]}-{c[1]}-wind{c[2] != (0.0, 0.0)}-adapt{c[3]}")
def test_kernel_matches_numpy_path_across_features(case: tuple) -> None:  # type: ignore[type-arg]
    """Kernel vs numpy path to 1e-9 (m, rad, m/s) on every recorded series, the final state and the
    metrics, and each case's features really act (adaptation started, limits hit, loiter turns)."""
    p, s0 = _feature_case(case, seed=case[0] * 7 + len(case[1]))
    dt, mission = case[-2:]
    a = simulate(p, s0, duration_s=mission, dt_s=dt, backend="numpy", record_every=2)
    b = simulate(p, s0, duration_s=mission, dt_s=dt, backend="numba", record_every=2)
    assert (a.backend, b.backend) == ("numpy", "numba")
    assert a.final_state.shape == b.final_state.shape == (7 if p.adaptive else 3, case[0])
    assert _max_diff(a, b) < 1e-9
    _close_metrics(a, b)
    sa = a.series
    assert sa is not None
    if p.adaptive:  # the estimator started for every UAV and moved
        assert np.all(np.abs(sa.estimate_x_mps[-1]) + np.abs(sa.estimate_y_mps[-1]) > 0.0)
    if p.airspeed_max_mps - p.airspeed_min_mps < 10.0:  # tight limits: the airspeed saturates
        assert (
            np.isclose(sa.airspeed_mps, p.airspeed_max_mps).any()
            or np.isclose(sa.airspeed_mps, p.airspeed_min_mps).any()
        )
    assert np.isclose(np.abs(sa.turn_rate_radps), p.turn_rate_max_radps).any()  # the turn-rate limit acts
    if p.target_velocity_mps != (0.0, 0.0):
        assert sa.target_x_m[-1] == pytest.approx(150.0 + mission * p.target_velocity_mps[0])
