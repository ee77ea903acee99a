"""Monte Carlo initial states and summaries (DESIGN §8 ``--monte-carlo``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_core.metrics import RunMetrics

__all__ = ["draw_initial_states", "summarise"]

F64 = NDArray[np.float64]


def draw_initial_states(
    listed_states: ArrayLike,
    runs: int,
    *,
    seed: int,
    target_position_m: tuple[float, float],
    slot_order: Sequence[int],
    ccw: bool,
) -> F64:
    """(runs, n, 3) initial states (x m, y m, heading rad), slot order per run.

    ``listed_states``: (n, 3) states in listing order (inertial ENU); ``slot_order``: listing
    indices in slot order; ``ccw``: slots follow the initial bearings (a spec's ``ordering: ccw``).
    Run 0 is the listed states in ``slot_order``. Every other run redraws each UAV's bearing
    uniformly in [0, 2 pi), its range uniformly in [0.5, 1.5] x its listed range (seen from
    ``target_position_m``), and its heading uniformly. With ``ccw`` each run's slots are
    re-sorted by its own initial bearings, else they keep ``slot_order``.
    """
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    rng = np.random.default_rng(seed)
    listed = np.asarray(listed_states, dtype=np.float64).reshape(-1, 3)
    n = listed.shape[0]
    tx, ty = target_position_m
    ranges = np.hypot(listed[:, 0] - tx, listed[:, 1] - ty)
    out = np.empty((runs, n, 3))
    out[0] = listed[np.asarray(slot_order, dtype=int)]
    for b in range(1, runs):
        bearing = rng.uniform(0.0, 2.0 * math.pi, n)
        rng_m = ranges * rng.uniform(0.5, 1.5, n)
        heading = rng.uniform(-math.pi, math.pi, n)
        st = np.stack([tx + rng_m * np.cos(bearing), ty + rng_m * np.sin(bearing), heading], axis=-1)
        order = np.argsort(bearing, kind="stable") if ccw else np.asarray(slot_order, dtype=int)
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
