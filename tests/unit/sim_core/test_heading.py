"""CONTROL_SPEC §6: heading feedback with saturation and the explicit loiter capture."""

import math

import numpy as np
import pytest

from protocol.mission import MissionSpec
from sim_core.guidance import desired_heading
from sim_core.heading import (
    LOITER,
    TRACK,
    heading_rate_command,
    heading_rate_command_scalar,
    loiter_capture_command,
    phase_rate_command,
)
from skyring.offline import simulate_spec


def test_unsaturated_error_decays_exponentially() -> None:
    """psi_e(t) = psi_e0 e^{-k t} when psi_d(t) = w t and no saturation (§6)."""
    k, w, dt = 0.5, 0.05, 1e-3
    psi = 0.4
    for i in range(5000):
        t = i * dt

        # RK4 on psi_dot = u2(t, psi)
        def f(tt: float, p: float) -> float:
            return float(heading_rate_command(p, w * tt, w, gain_per_s=k, turn_rate_max_radps=10.0))

        k1 = f(t, psi)
        k2 = f(t + dt / 2, psi + dt / 2 * k1)
        k3 = f(t + dt / 2, psi + dt / 2 * k2)
        k4 = f(t + dt, psi + dt * k3)
        psi += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert psi - w * 5.0 == pytest.approx(0.4 * math.exp(-k * 5.0), rel=1e-9)


def test_saturation() -> None:
    u2 = heading_rate_command(np.array([3.0, -3.0, 0.01]), 0.0, 0.0, gain_per_s=0.5, turn_rate_max_radps=0.3)
    assert u2.tolist() == pytest.approx([-0.3, 0.3, -0.005])


def test_loiter_command_turns_at_limit_then_tracks() -> None:
    u2, ph = loiter_capture_command(1.0, 0.0, 0.02, LOITER, 1.0, gain_per_s=0.5, turn_rate_max_radps=0.3)
    assert float(u2) == -0.3 and int(ph) == LOITER
    u2, ph = loiter_capture_command(-0.01, 0.0, 0.02, LOITER, 1.0, gain_per_s=0.5, turn_rate_max_radps=0.3)
    assert int(ph) == TRACK and float(u2) == pytest.approx(0.02 + 0.005)


@pytest.mark.parametrize("mode", ["loiter", "saturated"])
def test_capture_from_600_600_for_24_headings(mode: str) -> None:
    """§12: explicit loiter capture within 10.75 s (bound 13.5 s); saturated feedback within 17.2 s."""
    headings = np.arange(24) * 2 * math.pi / 24
    uavs = [{"id": f"u{i}", "position_m": [600.0, 600.0], "heading_rad": float(h)} for i, h in enumerate(headings)]
    worst = 0.0
    for u in uavs:
        spec = MissionSpec.model_validate({"uavs": [u], "heading_capture": mode})
        res = simulate_spec(spec, duration_s=25.0, dt_s=0.01)
        s = res.series
        assert s is not None
        pd = desired_heading(s.x_m[:, 0], s.y_m[:, 0], radius_m=300.0)
        err = np.abs(np.angle(np.exp(1j * (s.heading_rad[:, 0] - pd))))
        ok = err < math.radians(0.5)
        assert ok[-1]
        bad = np.flatnonzero(~ok)
        worst = max(worst, float(s.t_s[bad[-1] + 1]) if bad.size else 0.0)
    if mode == "loiter":
        assert worst <= 13.5
        assert worst == pytest.approx(10.75, abs=0.3)
    else:
        assert worst == pytest.approx(17.2, abs=0.3)


def _scalar_reference(psi: np.ndarray, psi_d: np.ndarray, rate: np.ndarray, k: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The per-UAV twin applied element by element (plain floats, no numpy in the law)."""
    out = np.empty(psi.shape)
    for idx in np.ndindex(psi.shape):
        out[idx] = heading_rate_command_scalar(
            float(psi[idx]),
            float(psi_d[idx]),
            float(rate[idx]),
            gain_per_s=float(k[idx]),
            turn_rate_max_radps=float(w[idx]),
        )
    return out


@pytest.mark.parametrize("shape", [(1,), (4,), (1000,), (10, 5)])
def test_batched_state_and_per_uav_limits_match_the_scalar_twin(shape: tuple[int, ...]) -> None:
    """State of any leading batch shape; gain and turn-rate limit one per UAV (last axis), broadcast."""
    rng = np.random.default_rng(sum(shape))
    n = shape[-1]
    psi = rng.uniform(-4.0, 4.0, shape)
    psi_d = rng.uniform(-math.pi, math.pi, shape)
    rate = rng.uniform(-0.2, 0.2, shape)
    k = rng.uniform(0.1, 2.0, n)
    w = rng.uniform(0.05, 0.6, n)
    u2 = heading_rate_command(psi, psi_d, rate, gain_per_s=k, turn_rate_max_radps=w)
    assert u2.shape == shape
    kb, wb = np.broadcast_to(k, shape), np.broadcast_to(w, shape)
    assert np.array_equal(u2, _scalar_reference(psi, psi_d, rate, kb, wb))
    assert np.all(np.abs(u2) <= wb)  # each UAV within its own limit
    # unsaturated entries follow -k psi_e + psi_d_dot exactly (§6); saturated ones sit on their own limit
    pe = np.angle(np.exp(1j * (psi - psi_d)))
    free = np.abs(-kb * pe + rate) < wb
    assert np.allclose(u2[free], (-kb * pe + rate)[free], rtol=0, atol=1e-12)
    assert np.array_equal(np.abs(u2[~free]), wb[~free])
    if n > 1:  # a scalar limit is the same as an array of equal limits
        same = heading_rate_command(psi, psi_d, rate, gain_per_s=0.5, turn_rate_max_radps=0.3)
        assert np.array_equal(
            same,
            heading_rate_command(psi, psi_d, rate, gain_per_s=np.full(n, 0.5), turn_rate_max_radps=np.full(n, 0.3)),
        )


def test_phase_command_with_per_uav_limits() -> None:
    """LOITER turns at each UAV's own limit against sign(psi_e0); TRACK flies the feedback law."""
    psi = np.array([[1.0, -1.0, 0.2], [0.5, 0.5, 0.5]])
    phase = np.array([[LOITER, LOITER, TRACK], [TRACK, LOITER, TRACK]], dtype=np.int8)
    sign = np.array([[1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    w = np.array([0.1, 0.2, 0.3])
    u2 = phase_rate_command(psi, 0.0, 0.01, phase, sign, gain_per_s=0.5, turn_rate_max_radps=w)
    assert u2.ravel().tolist() == pytest.approx([-0.1, 0.2, -0.09, -0.1, -0.2, -0.24], abs=1e-15)
    for idx in np.ndindex(psi.shape):
        twin = heading_rate_command_scalar(
            float(psi[idx]),
            0.0,
            0.01,
            int(phase[idx]),
            float(sign[idx]),
            gain_per_s=0.5,
            turn_rate_max_radps=float(w[idx[1]]),
        )
        assert twin == u2[idx]
