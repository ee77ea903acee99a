"""CONTROL_SPEC §8: hard conditions raise InfeasibleMission naming the condition; sufficient ones warn."""

import math

import pytest

from protocol.feasibility import (
    InfeasibleMission,
    Limits,
    alpha_max,
    assess,
    c_star_bound,
    gamma_condition_margin,
    orbit_requirements,
)
from protocol.presets import load_preset

LIM = Limits(300.0, 20.0, 5.0, 10.0, 30.0, 0.3)


def test_alpha_max_reference_value() -> None:
    assert alpha_max(nominal_airspeed_mps=20, airspeed_min_mps=10, airspeed_max_mps=30) == pytest.approx(0.1875)


def test_c_star_bound() -> None:
    assert c_star_bound(bound_mps=6.0, gamma=0.01) == pytest.approx(2 * math.log(2) * 600)


def test_s52_lower_bound_on_gamma_matches_spec_example() -> None:
    """§8: alpha = 0.1, kappa = 0.05, r0 = 707 m needs gamma >= 2.7."""
    lim = Limits(300.0, 20.0, 0.0, 10.0, 30.0, 0.3)
    kw = {"bound_mps": 2.0, "kappa": 0.05, "initial_range_m": 707.0, "speed_mps": 20.0, "lim": lim}
    lo, hi = 0.5, 20.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if gamma_condition_margin(gamma=mid, **kw) >= 0:
            hi = mid
        else:
            lo = mid
    assert hi == pytest.approx(2.7, abs=0.06)


def test_orbit_requirements_exact_steady_state() -> None:
    assert orbit_requirements(5.83, speed_mps=20.0, lim=LIM) == []
    bad = orbit_requirements(12.0, speed_mps=20.0, lim=LIM)
    assert [c for c, _ in bad] == ["v + |T| <= airspeed_max", "v - |T| >= airspeed_min"]
    assert orbit_requirements(25.0, speed_mps=20.0, lim=LIM)[0][0] == "|T| < v"


def test_truth_outside_estimator_box_is_rejected() -> None:
    with pytest.raises(InfeasibleMission) as e:
        assess(LIM, n_uavs=2, lumped_unknown_mps=(5.0, -3.0), adaptive=True, bound_mps=4.0)
    assert e.value.condition == "max(|T_x|, |T_y|) < adaptive.bound_mps"
    assert e.value.values == {"Tx": 5.0, "Ty": -3.0, "T*": 4.0}


def test_box_worst_case_beyond_limits_is_rejected() -> None:
    with pytest.raises(InfeasibleMission, match=r"worst T in the box"):
        assess(LIM, n_uavs=1, adaptive=True, bound_mps=9.0)


def test_target_faster_than_uav_is_rejected() -> None:
    with pytest.raises(InfeasibleMission, match=r"\|T\| < v"):
        assess(LIM, n_uavs=1, lumped_unknown_mps=(25.0, 0.0))


def test_paper_moving_target_case_only_warns() -> None:
    """§12 (d): alpha = 0.3 > alpha_max violates only the sufficient condition."""
    rep = load_preset("paper-2uav-moving").feasibility()
    assert any("alpha_max" in w for w in rep.warnings)
    assert rep.figures["alpha"] == pytest.approx(0.3)


def test_paper_stationary_cases_are_clean() -> None:
    for name in ("paper-4uav-chain", "paper-4uav-ring", "single-uav-800"):
        assert load_preset(name).feasibility().warnings == []


def test_uncompensated_wind_warns_with_ripple_estimate() -> None:
    rep = assess(LIM, n_uavs=1, lumped_unknown_mps=(5.0, -3.0))
    assert any("ripple of about 61.8 m" in w for w in rep.warnings)
