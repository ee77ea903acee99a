"""Mission metrics (DESIGN §8): settle times, spacing errors, gaps, separation, constraints.

:class:`MetricsAccumulator` streams over the steps of a (batched) run, so a Monte Carlo batch
never stores its time series. Settle time = the first sample time after which the condition
holds at every later sample to the end of the run; ``None`` if it fails at the last sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_core.angles import TWO_PI
from sim_core.spacing import ccw_gaps, chain_errors, ring_gap_errors

__all__ = [
    "RADIUS_TOL_M",
    "SPACING_TOL_RAD",
    "MetricsAccumulator",
    "RunMetrics",
    "min_pairwise_separation",
    "settle_time",
    "spacing_errors",
]

F64 = NDArray[np.float64]
RADIUS_TOL_M = 1.0
SPACING_TOL_RAD = math.radians(1.0)
MAX_PAIRWISE_N = 512
"""Above this fleet size the O(n^2) separation metric is not computed (reported as None)."""


def spacing_errors(theta_rad: F64, *, architecture: str) -> F64:
    """The architecture's own error signal (rad), last axis: chain e_i (n-1), ring wrap(g_i - 2pi/n) (n)."""
    if theta_rad.shape[-1] < 2:
        return np.zeros((*theta_rad.shape[:-1], 0))
    if architecture == "ring":
        return ring_gap_errors(theta_rad)
    return chain_errors(theta_rad, spacing_rad=TWO_PI / theta_rad.shape[-1])


def min_pairwise_separation(x_m: F64, y_m: F64) -> F64:
    """Minimum horizontal distance (m) between any two UAVs along the last axis; inf for n < 2."""
    n = x_m.shape[-1]
    if n < 2:
        return np.full(x_m.shape[:-1], np.inf)
    dx = x_m[..., :, None] - x_m[..., None, :]
    dy = y_m[..., :, None] - y_m[..., None, :]
    d2 = dx * dx + dy * dy
    iu = np.triu_indices(n, 1)
    sep: F64 = np.sqrt(d2[..., iu[0], iu[1]].min(axis=-1))
    return sep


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
        self.track_separation = 2 <= n <= MAX_PAIRWISE_N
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

    def _flush(self) -> None:
        k = self._k
        if k == 0:
            return
        base = len(self.times) - k
        b = {name: arr[:k] for name, arr in self._buf.items()}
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
        bad = self._clip[:k] | (u1 < self.vmin - 1e-9) | (u1 > self.vmax + 1e-9) | (np.abs(u2) > self.wmax + 1e-9)
        self.violations += bad.any(axis=-1).sum(axis=0)
        if self.track_separation:
            self.min_sep = np.minimum(self.min_sep, min_pairwise_separation(b["x"], b["y"]).min(axis=0))
        self._k = 0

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
