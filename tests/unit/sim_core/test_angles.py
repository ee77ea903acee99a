"""CONTROL_SPEC §1: wrap to (-pi, pi], wrap2pi to [0, 2pi)."""

import math

import numpy as np
import pytest

from sim_core.angles import wrap, wrap2pi, wrap_scalar


@pytest.mark.parametrize(
    ("a", "expected"),
    [
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (0.0, 0.0),
        (-0.5, -0.5),
        (7.0, 7.0 - 2 * math.pi),
    ],
)
def test_wrap_half_open_interval(a: float, expected: float) -> None:
    assert float(wrap(a)) == pytest.approx(expected, abs=1e-15)
    assert wrap_scalar(a) == pytest.approx(expected, abs=1e-15)


def test_wrap_range_and_congruence() -> None:
    a = np.random.default_rng(1).uniform(-50, 50, 10_000)
    w = wrap(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    k = (a - w) / (2 * math.pi)
    assert np.allclose(k, np.round(k), atol=1e-12)
    assert np.array_equal(w, np.array([wrap_scalar(x) for x in a]))


def test_wrap2pi_range() -> None:
    a = np.r_[np.random.default_rng(2).uniform(-50, 50, 1000), -1e-18, 2 * math.pi, 0.0]
    w = wrap2pi(a)
    assert np.all(w >= 0) and np.all(w < 2 * math.pi)
    assert float(wrap2pi(-1e-18)) == 0.0 or float(wrap2pi(-1e-18)) < 2 * math.pi
