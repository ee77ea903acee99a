"""Driver of the compiled closed-loop kernel (:mod:`sim_core.kernel`) for ``simulate(backend="numba")``.

:func:`run_compiled` integrates a whole run in a few calls of the kernel (chunks of steps
bounded in memory, each integrating every batch member inside compiled code), folds each
chunk into the :class:`~sim_core.metrics.MetricsAccumulator` in one block and, when asked,
returns the recorded series (DESIGN §8). Same loop, same numbers as the numpy path
(CONTROL_SPEC §2–§9); the first call in a process loads the kernel from numba's on-disk
cache, or compiles it (seconds) when there is none.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from sim_core.closed_loop import LoopMode, LoopOutputs, LoopParams
from sim_core.kernel import NUMBA_AVAILABLE, OUT_ROWS, SAMPLE_ROWS, pack_params, run_chunk
from sim_core.kinematics import track_position
from sim_core.metrics import MetricsAccumulator, spacing_errors

__all__ = ["CHUNK_SAMPLES", "run_compiled"]

F64 = NDArray[np.float64]
CHUNK_SAMPLES = 1 << 20
"""Vehicle-samples per kernel call (a chunk of steps x batch x n), bounding the sample buffer (~100 MB)."""
_ROW = {name: i for i, name in enumerate(SAMPLE_ROWS)}
_SERIES_ROWS = {
    "x_m": "x",
    "y_m": "y",
    "heading_rad": "heading",
    "airspeed_mps": "airspeed",
    "turn_rate_radps": "turn_rate",
    "range_m": "range",
    "bearing_rad": "bearing",
    "estimate_x_mps": "est_x",
    "estimate_y_mps": "est_y",
}


def _series(p: LoopParams, t: F64, blocks: list[F64], shape: tuple[int, ...]) -> dict[str, F64]:
    """The recorded series (simulate's TimeSeries fields) from the kept sample blocks."""
    every = blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=1)
    out = {key: every[_ROW[row]].reshape(shape) for key, row in _SERIES_ROWS.items()}
    out["t_s"] = t
    out["spacing_error_rad"] = spacing_errors(out["bearing_rad"], architecture=p.architecture)
    tx, ty = track_position(t, position_m=p.target_position_m, velocity_mps=p.target_velocity_mps)
    out["target_x_m"], out["target_y_m"] = np.asarray(tx, dtype=np.float64), np.asarray(ty, dtype=np.float64)
    return out


def run_compiled(
    p: LoopParams,
    y: F64,
    mode: LoopMode,
    *,
    n_steps: int,
    dt_s: float,
    acc: MetricsAccumulator,
    record_every: int | None,
    progress: Callable[[float], None] | None = None,
) -> tuple[F64, LoopOutputs, dict[str, F64] | None]:
    """Run steps 0..n_steps from state ``y`` (rows, *batch, n) and ``mode`` (from ``initial_mode``).

    Returns the final state, the final outputs and, when ``record_every`` is set, the series
    sampled every ``record_every`` steps (arrays as :class:`sim_core.simulate.TimeSeries`).
    Raises RuntimeError when numba is not installed, ValueError for per-vehicle target tracks.
    """
    if not NUMBA_AVAILABLE:
        raise RuntimeError("backend 'numba' needs the numba package (pip install numba); use 'numpy' or 'scalar'")
    P = pack_params(p)
    rows, batch, n = y.shape[0], y.shape[1:-1], y.shape[-1]
    members = int(np.prod(batch, dtype=np.int64))
    S = np.ascontiguousarray(y.reshape(rows, members, n), dtype=np.float64)
    ref = np.ascontiguousarray(mode.theta_ref_rad.reshape(members, n), dtype=np.float64)
    on = np.ascontiguousarray(mode.adapting.reshape(members, n), dtype=np.bool_)
    phase = np.ascontiguousarray(mode.loiter_phase.reshape(members, n), dtype=np.int8)
    sign = np.ascontiguousarray(mode.loiter_sign.reshape(members, n), dtype=np.float64)
    flags = np.array([p.architecture == "ring", p.adaptive, p.heading_capture == "loiter"], dtype=np.bool_)
    chunk = max(1, min(n_steps + 1, CHUNK_SAMPLES // (members * n)))
    samples = np.empty((len(SAMPLE_ROWS), chunk, members, n))
    final = np.empty((len(OUT_ROWS), members, n))
    kept: list[F64] = []
    kept_t: list[F64] = []
    for k0 in range(0, n_steps + 1, chunk):
        k_end = min(k0 + chunk, n_steps + 1)
        run_chunk(S, ref, on, phase, sign, k0, k_end, n_steps, dt_s, P, flags, samples, final)
        m = k_end - k0
        t = np.arange(k0, k_end) * dt_s
        blk = samples[:, :m].reshape(len(SAMPLE_ROWS), m, *batch, n)
        row = _ROW
        acc.update_block(
            t,
            blk[row["x"]],
            blk[row["y"]],
            blk[row["range"]],
            blk[row["bearing"]],
            blk[row["airspeed"]],
            blk[row["turn_rate"]],
            blk[row["clipped"]] != 0.0,
        )
        if record_every is not None:
            first = -k0 % record_every
            view = blk[:, first::record_every]
            kept.append(view if m == n_steps + 1 else view.copy())  # one chunk: its buffer is not reused
            kept_t.append(t[first::record_every])
        if progress is not None:
            progress((k_end - 1) / n_steps)
    o = final.reshape(len(OUT_ROWS), *batch, n)
    out = LoopOutputs(
        airspeed_mps=o[0].copy(),
        turn_rate_radps=o[1].copy(),
        spacing_speed_mps=o[2].copy(),
        range_m=o[3].copy(),
        bearing_rad=o[4].copy(),
        heading_cmd_rad=o[5].copy(),
        estimate_x_mps=o[6].copy(),
        estimate_y_mps=o[7].copy(),
        airspeed_clipped=o[8] != 0.0,
    )
    series = None
    if record_every is not None:
        t_all = np.concatenate(kept_t)
        series = _series(p, t_all, kept, (t_all.size, *batch, n))
    return S.reshape(y.shape), out, series
