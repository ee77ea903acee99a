"""The predicted spacing convergence (sim_core.convergence): spectrum, rates and the closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_core.convergence import laplacian_rate, predict_convergence, spacing_time_s

DEG = math.pi / 180


@pytest.mark.parametrize("n", [3, 4, 7, 12])
def test_ring_rate_is_the_smallest_nonzero_laplacian_eigenvalue_times_dv_over_3rd(n: int) -> None:
    lam, sigma, mult = laplacian_rate("ring", n, airspeed_delta_max_mps=5.0, radius_m=300.0)
    assert lam == pytest.approx(2 - 2 * math.cos(2 * math.pi / n), rel=1e-9)
    assert sigma == pytest.approx(5.0 / 900.0 * lam, rel=1e-12) and mult == 1
    if n == 4:
        assert sigma == pytest.approx(0.0111, abs=5e-5)  # CONTROL_SPEC §9.2's figure


@pytest.mark.parametrize("n", [2, 3, 6, 12])
def test_chain_has_one_rate_dv_over_rd_with_a_jordan_block_of_n_minus_1(n: int) -> None:
    lam, sigma, mult = laplacian_rate("chain", n, airspeed_delta_max_mps=5.0, radius_m=300.0)
    assert (lam, mult) == (pytest.approx(1.0), n - 1)
    assert sigma == pytest.approx(5.0 / 300.0)


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="n >= 2"):
        laplacian_rate("ring", 1, airspeed_delta_max_mps=5.0, radius_m=300.0)
    with pytest.raises(ValueError, match="architecture"):
        laplacian_rate("star", 4, airspeed_delta_max_mps=5.0, radius_m=300.0)


def test_a_single_follower_matches_the_exact_tanh_solution() -> None:
    """Chain n = 2: edot = -sigma tanh(e) exactly on the circle, so sinh e(t) = sinh e0 e^{-sigma t}."""
    sigma = 5.0 / 300.0
    for e0 in (10 * DEG, 60 * DEG, 150 * DEG):
        t = spacing_time_s("chain", np.array([e0]), rate_per_s=sigma, multiplicity=1, unit_rate_per_s=sigma,
                           tol_rad=DEG)  # fmt: skip
        exact = math.log(math.sinh(e0) / math.sinh(DEG)) / sigma
        assert t == pytest.approx(exact, rel=2e-3), (e0, t, exact)


def test_ring_modes_decay_separately_so_a_fast_mode_error_settles_sooner() -> None:
    """Same largest error, in the slowest mode (m = 1) or in the fastest (m = n/2): the linear solution
    through L's eigenvectors tells them apart by the ratio of their eigenvalues."""
    n, sigma0 = 8, 5.0 / 900.0
    k = np.arange(n)
    slow = 20 * DEG * np.cos(2 * math.pi * k / n)
    fast = 20 * DEG * np.cos(math.pi * k)
    _, sigma, _ = laplacian_rate("ring", n, airspeed_delta_max_mps=5.0, radius_m=300.0)
    t_slow = spacing_time_s("ring", slow, rate_per_s=sigma, multiplicity=1, unit_rate_per_s=sigma0, tol_rad=DEG)
    t_fast = spacing_time_s("ring", fast, rate_per_s=sigma, multiplicity=1, unit_rate_per_s=sigma0, tol_rad=DEG)
    assert t_slow == pytest.approx(math.log(20) / sigma, rel=0.01)
    assert t_fast == pytest.approx(math.log(20) / (sigma0 * 4.0), rel=0.01)  # lambda_max = 4
    assert t_fast < t_slow / 3


def test_on_circle_at_even_spacing_nothing_is_left_to_converge() -> None:
    b = np.arange(5) * 2 * math.pi / 5
    p = np.column_stack([300 * np.cos(b), 300 * np.sin(b)])
    pred = predict_convergence("ring", p, target_m=(0.0, 0.0), radius_m=300.0, nominal_airspeed_mps=20.0,
                               airspeed_delta_max_mps=5.0)  # fmt: skip
    assert (pred.capture_s, pred.spacing_s, pred.total_s) == (0.0, 0.0, 0.0)
    assert pred.initial_error_max_deg == pytest.approx(0.0, abs=1e-9)
    assert set(pred.as_dict()) >= {"lambda_min", "rate_per_s", "multiplicity", "capture_s", "spacing_s", "total_s"}
