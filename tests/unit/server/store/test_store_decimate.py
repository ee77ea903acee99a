"""server.store.decimate: the telemetry decimation rule."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.store.decimate import decimated_indices, decimation_stride


@given(n=st.integers(0, 5000), m=st.integers(2, 600))
def test_keeps_first_and_last_and_at_most_max_points(n: int, m: int) -> None:
    kept = decimated_indices(n, m)
    assert len(kept) <= m
    assert kept == sorted(set(kept))
    if n == 0:
        assert kept == []
        return
    assert kept[0] == 0 and kept[-1] == n - 1
    if n <= m:
        assert kept == list(range(n))


@given(n=st.integers(3, 5000), m=st.integers(2, 600))
def test_uniform_stride_except_the_final_step(n: int, m: int) -> None:
    kept = decimated_indices(n, m)
    stride = decimation_stride(n, m)
    steps = [b - a for a, b in itertools.pairwise(kept)]
    assert all(s == stride for s in steps[:-1])
    assert 1 <= steps[-1] <= stride
    if n > m:
        assert stride == math.ceil((n - 1) / (m - 1))


def test_known_values() -> None:
    assert decimated_indices(10, 2) == [0, 9]
    assert decimated_indices(10, 3) == [0, 5, 9]
    assert decimated_indices(11, 3) == [0, 5, 10]
    assert decimated_indices(101, 11) == list(range(0, 101, 10))
    assert decimated_indices(1, 2) == [0]


@pytest.mark.parametrize("m", [1, 0, -3])
def test_budget_must_hold_first_and_last(m: int) -> None:
    with pytest.raises(ValueError, match="max_points must be >= 2"):
        decimated_indices(10, m)
