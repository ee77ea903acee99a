"""CONTROL_SPEC §6: heading feedback with saturation and the explicit loiter capture."""

import math

import numpy as np
import pytest

from protocol.mission import MissionSpec
from sim_core.guidance import desired_heading
from sim_core.heading import LOITER, TRACK, heading_rate_command, loiter_capture_command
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
