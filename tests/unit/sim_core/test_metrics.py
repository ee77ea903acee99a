"""Separation metrics (sim_core.metrics): the grid search against an O(n^2) brute force."""

import math

import numpy as np
import pytest

from sim_core.metrics import close_pairs, min_separation


def _brute(x: np.ndarray, y: np.ndarray) -> float:
    if x.shape[0] < 2:
        return math.inf
    d2 = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
    return float(np.sqrt(d2[np.triu_indices(x.shape[0], 1)].min()))


def _brute_pairs(x: np.ndarray, y: np.ndarray, z: np.ndarray, h: float, v: float) -> set[tuple[int, int]]:
    d2 = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
    i, j = np.nonzero(np.triu((d2 < h * h) & (np.abs(z[:, None] - z[None, :]) < v), 1))
    return set(zip(i.tolist(), j.tolist(), strict=True))


def _layout(kind: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if kind == "uniform":
        return rng.uniform(-1000, 1000, n), rng.uniform(-1000, 1000, n)
    if kind == "coincident":  # repeated points: distance 0
        k = rng.integers(0, max(1, n // 3), n)
        return 10.0 * k.astype(float), -4.0 * k.astype(float)
    if kind == "clustered":  # a tight cluster and far outliers (the bound is far from the answer)
        x, y = rng.normal(0, 1.0, n), rng.normal(0, 1.0, n)
        x[: n // 10] += rng.uniform(-1e6, 1e6, n // 10)
        return x, y
    if kind == "circle":
        b = rng.uniform(0, 2 * math.pi, n)
        return 300 * np.cos(b), 300 * np.sin(b)
    if kind == "line":
        return np.full(n, 3.0), rng.uniform(-5000, 5000, n)
    x, y = rng.uniform(-1e7, 1e7, n), rng.uniform(-1e7, 1e7, n)  # "huge": more than 2^20 cells a side
    x[1], y[1] = x[0] + 1e-3, y[0] - 2e-3
    return x, y


@pytest.mark.parametrize("kind", ["uniform", "coincident", "clustered", "circle", "line", "huge"])
@pytest.mark.parametrize("n", [1, 2, 3, 17, 400])
def test_min_separation_matches_brute_force(kind: str, n: int) -> None:
    rng = np.random.default_rng(n * 31 + len(kind))
    x, y = _layout(kind, n, rng) if not (kind == "huge" and n < 2) else _layout("uniform", n, rng)
    got = float(min_separation(x, y))
    want = _brute(x, y)
    assert got == want  # the same pair's distance, computed the same way: bit-equal
    if kind == "coincident" and n >= 3:
        assert got == 0.0


def test_min_separation_batched_leading_shape() -> None:
    """(batch, T, n) in, (batch, T) out: each row equals its own brute force."""
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-500, 500, (4, 6, 25)), rng.uniform(-500, 500, (4, 6, 25))
    x[1, 2, 7], y[1, 2, 7] = x[1, 2, 3], y[1, 2, 3]  # one row with a coincident pair
    got = min_separation(x, y)
    assert got.shape == (4, 6)
    for idx in np.ndindex(4, 6):
        assert got[idx] == _brute(x[idx], y[idx])
    assert got[1, 2] == 0.0
    assert min_separation(np.zeros((3, 1)), np.zeros((3, 1))).tolist() == [math.inf] * 3


def test_min_separation_of_200000_points_is_sub_quadratic() -> None:
    """A 447 x 447 lattice at 10 m with one point moved to 0.25 m of its neighbour: the n^2
    pair matrix would need 320 GB, the grid search needs a few candidates per point."""
    k = np.arange(447, dtype=float) * 10.0
    x, y = (a.ravel() for a in np.meshgrid(k, k))
    x, y = x.copy(), y.copy()
    x[1000] = x[1001] - 0.25
    y[1000] = y[1001]
    assert x.shape[0] == 199809
    assert float(min_separation(x, y)) == pytest.approx(0.25, abs=1e-9)
    sep, i, j = close_pairs(x, y, np.zeros_like(x), horizontal_m=5.0, vertical_m=1.0)
    assert sep == pytest.approx(0.25, abs=1e-9)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == [(1000, 1001)]


@pytest.mark.parametrize("kind", ["uniform", "coincident", "clustered", "circle", "line", "huge"])
@pytest.mark.parametrize("n", [1, 2, 50, 600])
def test_close_pairs_match_brute_force(kind: str, n: int) -> None:
    rng = np.random.default_rng(n + 7 * len(kind))
    x, y = _layout(kind, n, rng) if not (kind == "huge" and n < 2) else _layout("uniform", n, rng)
    z = rng.uniform(100, 160, n)
    sep, i, j = close_pairs(x, y, z, horizontal_m=50.0, vertical_m=30.0)
    assert sep == _brute(x, y)
    got = list(zip(i.tolist(), j.tolist(), strict=True))
    assert len(got) == len(set(got)) and all(a < b for a, b in got)
    assert set(got) == _brute_pairs(x, y, z, 50.0, 30.0)


def test_close_pairs_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="one-dimensional"):
        close_pairs(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), horizontal_m=1.0, vertical_m=1.0)
    with pytest.raises(ValueError, match="finite and >= 0"):
        close_pairs(np.zeros(3), np.zeros(3), np.zeros(3), horizontal_m=math.nan, vertical_m=1.0)
