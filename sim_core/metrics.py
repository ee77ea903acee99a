"""Mission metrics (DESIGN §8): settle times, spacing errors, gaps, separation, constraints.

:class:`MetricsAccumulator` streams over the steps of a (batched) run, so a Monte Carlo batch
never stores its time series. Settle time = the first sample time after which the condition
holds at every later sample to the end of the run; ``None`` if it fails at the last sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from sim_core.angles import TWO_PI
from sim_core.spacing import ccw_gaps, chain_errors, ring_gap_errors

__all__ = [
    "RADIUS_TOL_M",
    "SPACING_TOL_RAD",
    "MetricsAccumulator",
    "RunMetrics",
    "close_pairs",
    "min_separation",
    "settle_time",
    "spacing_errors",
]

F64 = NDArray[np.float64]
RADIUS_TOL_M = 1.0
SPACING_TOL_RAD = math.radians(1.0)


def spacing_errors(theta_rad: F64, *, architecture: str) -> F64:
    """The architecture's own error signal (rad), last axis: chain e_i (n-1), ring wrap(g_i - 2pi/n) (n)."""
    if theta_rad.shape[-1] < 2:
        return np.zeros((*theta_rad.shape[:-1], 0))
    if architecture == "ring":
        return ring_gap_errors(theta_rad)
    return chain_errors(theta_rad, spacing_rad=TWO_PI / theta_rad.shape[-1])


_CELL_BITS: Final = 21
"""Bits per cell coordinate in the grid key (row | cell x | cell y); cells per axis stay below 2^20."""
_MAX_CELLS: Final = float(1 << (_CELL_BITS - 1))
_MAX_ROWS: Final = 1 << (63 - 2 * _CELL_BITS)
DIRECT_PAIRS_MAX_N: Final = 32
"""Up to this many UAVs the closest pair is read off all n(n-1)/2 pairs (faster than the grid there)."""
_DIRECT_CHUNK: Final = 1 << 21
"""Pair distances held at once by the direct evaluation (rows are taken in chunks of this size)."""
_HALF_NEIGHBOURHOOD: Final = ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1))
"""The cell itself and four of its eight neighbours: every unordered pair of adjacent cells once."""


def _consecutive_bound2(x: F64, y: F64) -> F64:
    """Squared distance of the closest pair among neighbours in the order along each row's axis
    of larger extent: an upper bound on the closest pair (an actual pair's distance), (B, n) -> (B,).
    """
    wide_x = (x.max(axis=-1) - x.min(axis=-1)) >= (y.max(axis=-1) - y.min(axis=-1))
    order = np.argsort(np.where(wide_x[:, None], x, y), axis=-1)
    xs, ys = np.take_along_axis(x, order, -1), np.take_along_axis(y, order, -1)
    dx, dy = np.diff(xs, axis=-1), np.diff(ys, axis=-1)
    bound: F64 = (dx * dx + dy * dy).min(axis=-1)
    return bound


def _grid_pairs(x: F64, y: F64, cell_m: F64) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Candidate pairs (flat indices into the (B, n) rows, same row, each once): every pair closer
    than its row's ``cell_m`` (B,) along both axes is among them (uniform grid, half neighbourhood)."""
    b, n = x.shape
    x0, y0 = x.min(axis=-1, keepdims=True), y.min(axis=-1, keepdims=True)
    extent = np.maximum(x.max(axis=-1) - x0[:, 0], y.max(axis=-1) - y0[:, 0])
    # cells a hair larger than asked (rounding never splits a pair over two cells), at most 2^20 a side
    cell = np.maximum(np.maximum(cell_m, extent / _MAX_CELLS) * (1.0 + 1e-9), np.finfo(np.float64).tiny)[:, None]
    cx = np.floor((x - x0) / cell).astype(np.int64)
    cy = np.floor((y - y0) / cell).astype(np.int64) + 1  # + 1: the neighbour below stays >= 0
    key = (np.arange(b, dtype=np.int64)[:, None] << (2 * _CELL_BITS)) | (cx << _CELL_BITS) | cy
    flat = key.ravel()
    order = np.argsort(flat, kind="stable")
    ks = flat[order]
    # the occupied cells: key, first and one-past-last position in sorted order, and each point's cell
    first = np.flatnonzero(np.concatenate(([True], ks[1:] != ks[:-1])))
    cells = ks[first]
    ends = np.append(first[1:], ks.size)
    cell_of = np.cumsum(np.concatenate(([False], ks[1:] != ks[:-1])))
    pos = np.arange(b * n)
    found_a: list[NDArray[np.intp]] = []
    found_b: list[NDArray[np.intp]] = []
    for ox, oy in _HALF_NEIGHBOURHOOD:
        if (ox, oy) == (0, 0):  # later points of the same cell
            lo, hi = pos + 1, ends[cell_of]
        else:
            want = cells + ((ox << _CELL_BITS) + oy)
            at = np.minimum(np.searchsorted(cells, want), cells.size - 1)
            hit = cells[at] == want
            lo = np.where(hit, first[at], 0)[cell_of]
            hi = np.where(hit, ends[at], 0)[cell_of]
        count = np.maximum(hi - lo, 0)
        total = int(count.sum())
        if total == 0:
            continue
        start = np.cumsum(count) - count
        second = np.repeat(lo, count) + (np.arange(total) - np.repeat(start, count))
        found_a.append(order[np.repeat(pos, count)])
        found_b.append(order[second])
    if not found_a:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    return np.concatenate(found_a), np.concatenate(found_b)


def _pair_d2(x: F64, y: F64, a: NDArray[np.intp], b: NDArray[np.intp]) -> F64:
    xf, yf = x.ravel(), y.ravel()
    dx, dy = xf[a] - xf[b], yf[a] - yf[b]
    d2: F64 = dx * dx + dy * dy
    return d2


def _row_min(rows: int, n: int, a: NDArray[np.intp], d2: F64) -> F64:
    best = np.full(rows, np.inf)
    np.minimum.at(best, a // n, d2)
    return best


def _all_pairs_min2(x: F64, y: F64) -> F64:
    """Squared closest-pair distance per row of (B, n) over all n(n-1)/2 pairs, rows in chunks.

    The pairs (i, i + s) for each offset s are two slices of a row: no index gathers.
    """
    n = x.shape[1]
    step = max(1, _DIRECT_CHUNK // n)
    out = np.full(x.shape[0], np.inf)
    for k in range(0, x.shape[0], step):
        xs, ys, best = x[k : k + step], y[k : k + step], out[k : k + step]
        for s in range(1, n):
            dx, dy = xs[:, s:] - xs[:, :-s], ys[:, s:] - ys[:, :-s]
            np.minimum(best, (dx * dx + dy * dy).min(axis=-1), out=best)
    return out


def _min_separation2(x: F64, y: F64) -> F64:
    """Squared closest-pair distance per row of (B, n), n >= 2.

    Grid cells as large as an upper bound of the closest pair (so it lies in adjacent cells:
    exact) and no larger (few points per cell); rows with coincident points are 0 at once.
    """
    if x.shape[1] <= DIRECT_PAIRS_MAX_N:
        return _all_pairs_min2(x, y)
    best = _consecutive_bound2(x, y)
    rows = np.flatnonzero(best > 0.0)
    for k in range(0, rows.size, _MAX_ROWS):
        sel = rows[k : k + _MAX_ROWS]
        xs, ys = x[sel], y[sel]
        a, b = _grid_pairs(xs, ys, np.sqrt(best[sel]))
        best[sel] = _row_min(sel.size, x.shape[1], a, _pair_d2(xs, ys, a, b))
    return best


def min_separation(x_m: F64, y_m: F64) -> F64:
    """Minimum horizontal distance (m) between any two UAVs along the last axis; inf for n < 2.

    ``x_m``, ``y_m``: ENU metres, shape ``(*batch, n)``; returns ``(*batch,)``. Exact. Above
    :data:`DIRECT_PAIRS_MAX_N` UAVs in O(n log n) plus the pairs in adjacent cells of a grid as
    fine as the closest pair allows (about n for any set of bounded density), never the n^2
    pair matrix; small fleets (the paper's, a Monte Carlo batch of them) read all pairs.
    """
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    batch, n = x.shape[:-1], x.shape[-1]
    if n < 2:
        return np.full(batch, np.inf)
    sep: F64 = np.sqrt(_min_separation2(x.reshape(-1, n), y.reshape(-1, n))).reshape(batch)
    return sep


def close_pairs(
    x_m: F64, y_m: F64, z_m: F64, *, horizontal_m: float, vertical_m: float
) -> tuple[float, NDArray[np.int64], NDArray[np.int64]]:
    """Minimum horizontal separation and the close pairs of one set of UAVs (ENU m, shape (n,)).

    Returns ``(min_sep_m, i, j)``: the minimum horizontal distance over all pairs (``inf`` for
    n < 2) and the index pairs ``i < j``, each once, with horizontal distance < ``horizontal_m``
    and ``|z_i - z_j| < vertical_m`` (separation alerts, DESIGN §1). Exact; cost as
    :func:`min_separation` with cells of at least ``horizontal_m``.
    """
    if not (math.isfinite(horizontal_m) and horizontal_m >= 0 and vertical_m >= 0):
        raise ValueError(f"horizontal_m and vertical_m must be finite and >= 0, got {horizontal_m}, {vertical_m}")
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    if x.ndim != 1 or x.shape != y.shape or x.shape != z.shape:
        raise ValueError(f"x_m, y_m, z_m must be one-dimensional of one length, got {x.shape}, {y.shape}, {z.shape}")
    empty = np.zeros(0, dtype=np.int64)
    if x.shape[0] < 2:
        return math.inf, empty, empty
    xr, yr = x[None], y[None]
    # cells of at least H hold every close pair in adjacent cells, and the closest pair (its
    # distance is at most the bound): exact
    cell = np.maximum(horizontal_m, np.sqrt(_consecutive_bound2(xr, yr)))
    a, b = _grid_pairs(xr, yr, cell)
    d2 = _pair_d2(xr, yr, a, b)
    best = _row_min(1, x.shape[0], a, d2)
    close = (d2 < horizontal_m * horizontal_m) & (np.abs(z[a] - z[b]) < vertical_m)
    i, j = a[close].astype(np.int64), b[close].astype(np.int64)
    return math.sqrt(float(best[0])), np.minimum(i, j), np.maximum(i, j)


def settle_time(t_s: F64, ok: NDArray[np.bool_]) -> float | None:
    """First time after which ``ok`` holds to the end (ok shape (T,)); None if ok[-1] is False."""
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t_s[0] if bad.size == 0 else t_s[bad[-1] + 1])


@dataclass
class RunMetrics:
    """Summary of one run (DESIGN §8 keys)."""

    radius_settle_s: float | None
    spacing_settle_s: float | None
    final_radius_error_max_m: float
    final_spacing_error_max_deg: float
    airspeed_range_mps: tuple[float, float]
    turn_rate_max_abs_radps: float
    constraint_violations: int
    min_separation_m: float | None
    final_gaps_deg: list[float]

    @property
    def converged(self) -> bool:
        return self.radius_settle_s is not None and self.spacing_settle_s is not None


class MetricsAccumulator:
    """Streams metrics over steps of a batch ``(*batch, n)`` (CONTROL_SPEC §12 definitions).

    Samples are buffered and reduced in chunks, so the per-step cost is a few array copies
    (numpy's per-call overhead would otherwise dominate small fleets).
    """

    CHUNK = 512

    def __init__(
        self,
        batch_shape: tuple[int, ...],
        n: int,
        *,
        radius_m: float,
        architecture: str,
        airspeed_limits_mps: tuple[float, float],
        turn_rate_max_radps: float,
    ):
        self.radius_m = radius_m
        self.architecture = architecture
        self.vmin, self.vmax = airspeed_limits_mps
        self.wmax = turn_rate_max_radps
        self.n = n
        self.batch_shape = batch_shape
        self.times: list[float] = []
        self.radius_last_bad = np.full(batch_shape, -1, dtype=np.int64)
        self.spacing_last_bad = np.full(batch_shape, -1, dtype=np.int64)
        self.u1_min = np.full(batch_shape, np.inf)
        self.u1_max = np.full(batch_shape, -np.inf)
        self.u2_max = np.zeros(batch_shape)
        self.violations = np.zeros(batch_shape, dtype=np.int64)
        self.min_sep = np.full(batch_shape, np.inf)
        self.track_separation = n >= 2
        self.last_r_err = np.zeros(batch_shape)
        self.last_s_err = np.zeros(batch_shape)
        self.last_gaps = np.zeros((*batch_shape, n))
        shape = (self.CHUNK, *batch_shape, n)
        self._buf = {k: np.empty(shape) for k in ("x", "y", "r", "th", "u1", "u2")}
        self._clip = np.empty(shape, dtype=bool)
        self._k = 0

    def update(
        self,
        t_s: float,
        x_m: F64,
        y_m: F64,
        range_m: F64,
        bearing_rad: F64,
        airspeed_mps: F64,
        turn_rate_radps: F64,
        airspeed_clipped: NDArray[np.bool_],
    ) -> None:
        """Add the sample at time t_s (arrays (*batch, n))."""
        k, b = self._k, self._buf
        b["x"][k], b["y"][k], b["r"][k], b["th"][k] = x_m, y_m, range_m, bearing_rad
        b["u1"][k], b["u2"][k] = airspeed_mps, turn_rate_radps
        self._clip[k] = airspeed_clipped
        self.times.append(t_s)
        self._k = k + 1
        if self._k == self.CHUNK:
            self._flush()

    def update_block(
        self,
        t_s: F64,
        x_m: F64,
        y_m: F64,
        range_m: F64,
        bearing_rad: F64,
        airspeed_mps: F64,
        turn_rate_radps: F64,
        airspeed_clipped: NDArray[np.bool_],
    ) -> None:
        """Add k consecutive samples at once: times (k,), arrays (k, *batch, n); same result as k updates."""
        self._flush()
        times = np.asarray(t_s, dtype=np.float64)
        if times.size == 0:
            return
        self.times.extend(times.tolist())
        b = {"x": x_m, "y": y_m, "r": range_m, "th": bearing_rad, "u1": airspeed_mps, "u2": turn_rate_radps}
        self._reduce(len(self.times) - times.size, b, airspeed_clipped)

    def _flush(self) -> None:
        k = self._k
        if k == 0:
            return
        self._reduce(len(self.times) - k, {name: arr[:k] for name, arr in self._buf.items()}, self._clip[:k])
        self._k = 0

    def _reduce(self, base: int, b: dict[str, F64], clip: NDArray[np.bool_]) -> None:
        """Fold the samples ``b`` (each (k, *batch, n)), the first at sample index ``base``, into the totals."""
        k = clip.shape[0]
        r_err = np.abs(b["r"] - self.radius_m).max(axis=-1)
        s = np.abs(spacing_errors(b["th"], architecture=self.architecture))
        s_err = s.max(axis=-1) if s.shape[-1] else np.zeros(r_err.shape)
        idx = np.arange(k).reshape((k,) + (1,) * len(self.batch_shape))
        self.radius_last_bad = np.maximum(self.radius_last_bad, np.where(r_err >= RADIUS_TOL_M, base + idx, -1).max(0))
        self.spacing_last_bad = np.maximum(
            self.spacing_last_bad, np.where(s_err >= SPACING_TOL_RAD, base + idx, -1).max(0)
        )
        self.last_r_err, self.last_s_err = r_err[-1], s_err[-1]
        self.last_gaps = ccw_gaps(b["th"][-1])
        u1, u2 = b["u1"], b["u2"]
        self.u1_min = np.minimum(self.u1_min, u1.min(axis=(0, -1)))
        self.u1_max = np.maximum(self.u1_max, u1.max(axis=(0, -1)))
        self.u2_max = np.maximum(self.u2_max, np.abs(u2).max(axis=(0, -1)))
        bad = clip | (u1 < self.vmin - 1e-9) | (u1 > self.vmax + 1e-9) | (np.abs(u2) > self.wmax + 1e-9)
        self.violations += bad.any(axis=-1).sum(axis=0)
        if self.track_separation:
            self.min_sep = np.minimum(self.min_sep, min_separation(b["x"], b["y"]).min(axis=0))

    def result(self, index: tuple[int, ...] = ()) -> RunMetrics:
        """Metrics of one batch member (``()`` when unbatched)."""
        self._flush()
        last = len(self.times) - 1

        def settle(last_bad: NDArray[np.int64]) -> float | None:
            i = int(last_bad[index])
            return None if i >= last else self.times[i + 1]

        return RunMetrics(
            radius_settle_s=settle(self.radius_last_bad),
            spacing_settle_s=settle(self.spacing_last_bad),
            final_radius_error_max_m=float(self.last_r_err[index]),
            final_spacing_error_max_deg=math.degrees(float(self.last_s_err[index])),
            airspeed_range_mps=(float(self.u1_min[index]), float(self.u1_max[index])),
            turn_rate_max_abs_radps=float(self.u2_max[index]),
            constraint_violations=int(self.violations[index]),
            min_separation_m=float(self.min_sep[index]) if self.track_separation else None,
            final_gaps_deg=[math.degrees(float(g)) for g in self.last_gaps[index]] if self.n > 1 else [360.0],
        )
