"""CONTROL_SPEC §9.1–§9.2: chain and ring spacing laws and the continuous-bearing bookkeeping."""

import math

import numpy as np
import pytest

from sim_core.angles import TWO_PI
from sim_core.spacing import (
    ccw_gaps,
    chain_errors,
    chain_speeds,
    continuous_ring_bearings,
    ring_errors,
    ring_gap_errors,
    ring_gaps,
    ring_speeds,
)

RD, V0, DV = 300.0, 20.0, 5.0


def test_chain_errors_are_wrapped_and_leader_flies_nominal() -> None:
    th = np.array([0.0, math.pi / 2 + 0.3, math.pi + 0.3 + 3.0, 0.1])
    e = chain_errors(th, spacing_rad=math.pi / 2)
    assert e == pytest.approx([0.3, 3.0, 0.1 - 3.3 - 1.5 * math.pi + 2 * math.pi])  # last one wrapped by +2 pi
    r2 = np.full(4, RD**2)
    v = chain_speeds(th, r2, radius_m=RD, nominal_mps=V0, delta_max_mps=DV, spacing_rad=math.pi / 2)
    assert v[-1] == V0
    # on the circle the radius factor is 1: v_i = v0 + dV tanh(e_i)
    assert v[:-1] == pytest.approx(V0 + DV * np.tanh(e))


def test_chain_speeds_stay_in_band_when_neighbours_outside_rd() -> None:
    rng = np.random.default_rng(0)
    th = rng.uniform(-10, 10, (1000, 5))
    r = rng.uniform(RD, 3000, (1000, 5))
    v = chain_speeds(th, r**2, radius_m=RD, nominal_mps=V0, delta_max_mps=DV, spacing_rad=TWO_PI / 5)
    assert np.all(v >= V0 - DV - 1e-12) and np.all(v <= V0 + DV + 1e-12)


def test_ring_equilibrium_is_even_spacing_and_needs_no_n() -> None:
    for n in (2, 3, 4, 7):
        th = np.arange(n) * TWO_PI / n + 0.4
        r2 = np.full(n, RD**2)
        assert ring_errors(th) == pytest.approx(np.zeros(n), abs=1e-12)
        assert ring_speeds(th, r2, radius_m=RD, nominal_mps=V0, delta_max_mps=DV) == pytest.approx(np.full(n, V0))
        assert ring_gaps(th).sum() == pytest.approx(TWO_PI)


def test_ring_law_moves_to_the_midpoint() -> None:
    th = np.array([0.0, 0.2, math.pi])  # UAV 1 is ahead of the midpoint of its neighbours
    e = ring_errors(th)
    v = ring_speeds(th, np.full(3, RD**2), radius_m=RD, nominal_mps=V0, delta_max_mps=DV)
    assert e[1] == pytest.approx(0.2 - (0.0 + math.pi) / 2)
    assert v[1] > V0  # behind the midpoint: speed up


def test_gap_sum_is_two_pi_for_any_representatives() -> None:
    rng = np.random.default_rng(3)
    th = rng.uniform(-20, 20, (500, 6))
    assert np.allclose(ring_gaps(th).sum(axis=-1), TWO_PI, atol=1e-12)
    assert ring_gap_errors(th).shape == (500, 6)


def test_continuous_bearings_ccw_order_gives_gaps_in_0_2pi() -> None:
    rng = np.random.default_rng(4)
    raw = np.sort(rng.uniform(0, TWO_PI, (300, 5)), axis=-1)
    raw = np.angle(np.exp(1j * raw))  # as atan2 would return them
    th = continuous_ring_bearings(raw)
    g = ring_gaps(th)
    assert np.all(g >= 0) and np.all(g < TWO_PI)
    assert np.allclose(np.angle(np.exp(1j * (th - raw))), 0, atol=1e-12)


def test_continuous_bearings_non_ccw_order_takes_shortest_steps() -> None:
    # the seed's numbering: bearings 45, -143.13, 135, -8.13 deg -> 45, 216.87, 135, -8.13
    raw = np.arctan2([500, -600, 500, -100], [500, -800, -500, 700])
    th = continuous_ring_bearings(raw)
    assert np.degrees(th) == pytest.approx([45.0, 216.8699, 135.0, -8.1301], abs=1e-3)
    assert ring_gaps(th).sum() == pytest.approx(TWO_PI)


def test_ccw_gaps_in_range() -> None:
    th = np.array([0.1, 2.0, 4.0])
    g = ccw_gaps(th)
    assert g.sum() == pytest.approx(TWO_PI)
    assert np.all(g >= 0)
