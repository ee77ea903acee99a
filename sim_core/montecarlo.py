"""Monte Carlo initial states and summaries (DESIGN §8 ``--monte-carlo``)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim_core.metrics import RunMetrics
from sim_core.mission import MissionSpec, slot_order
from sim_core.simulate import initial_state

__all__ = ["draw_initial_states", "summarise"]

F64 = NDArray[np.float64]


def draw_initial_states(spec: MissionSpec, runs: int, *, seed: int) -> F64:
    """(runs, n, 3) initial states (x m, y m, heading rad), slot order per run.

    Run 0 is the spec as given. Every other run redraws each UAV's bearing uniformly in
    [0, 2 pi), its range uniformly in [0.5, 1.5] x its spec range, and its heading uniformly.
    With ``ordering: ccw`` each run's slots are re-sorted by its own initial bearings.
    """
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    rng = np.random.default_rng(seed)
    n = spec.n_uavs
    tx, ty = spec.target.position_m
    listed = np.array([[u.position_m[0], u.position_m[1], u.heading_rad] for u in spec.uavs])
    ranges = np.hypot(listed[:, 0] - tx, listed[:, 1] - ty)
    out = np.empty((runs, n, 3))
    out[0] = initial_state(spec)
    for b in range(1, runs):
        bearing = rng.uniform(0.0, 2.0 * math.pi, n)
        rng_m = ranges * rng.uniform(0.5, 1.5, n)
        heading = rng.uniform(-math.pi, math.pi, n)
        st = np.stack([tx + rng_m * np.cos(bearing), ty + rng_m * np.sin(bearing), heading], axis=-1)
        order = np.argsort(bearing, kind="stable") if spec.ordering == "ccw" else np.array(slot_order(spec))
        out[b] = st[order]
    return out


def _stats(values: list[float | None]) -> dict[str, float | None]:
    arr = np.array([math.inf if v is None else v for v in values], dtype=float)

    def q(p: float) -> float | None:
        x = float(np.quantile(arr, p, method="inverted_cdf"))
        return None if math.isinf(x) else round(x, 6)

    return {"p50": q(0.5), "p90": q(0.9), "max": q(1.0)}


def summarise(metrics: list[RunMetrics]) -> dict[str, object]:
    """DESIGN §8 Monte Carlo summary; unconverged runs count as +inf (null if a quantile hits one)."""
    conv = sum(m.converged for m in metrics)
    return {
        "runs": len(metrics),
        "converged_fraction": conv / len(metrics),
        "radius_settle_s": _stats([m.radius_settle_s for m in metrics]),
        "spacing_settle_s": _stats([m.spacing_settle_s for m in metrics]),
        "min_separation_m": _stats([m.min_separation_m for m in metrics]),
    }
