"""Offline batch simulation of a mission (DESIGN §7–§8): fixed-step RK4, no clock, no I/O.

Plain inputs (DESIGN §2: sim_core never sees a MissionSpec): the loop parameters
(:class:`~sim_core.closed_loop.LoopParams`, :func:`~sim_core.closed_loop.loop_params`) and
the initial states in slot order; ``skyring.offline`` runs a spec through it.
One code path serves one UAV, a fleet and a Monte Carlo batch: initial states of shape
``(*batch, n, 3)`` (x m, y m, heading rad; inertial ENU, slot order) give state arrays
``(7, *batch, n)``. Backends: ``"numpy"`` (the vectorised laws, the Monte Carlo batch path),
``"scalar"`` (the per-UAV Python loop, :mod:`sim_core.scalar_loop`), ``"numba"`` (the whole
loop compiled, :mod:`sim_core.kernel`; needs the numba package) and ``"auto"``: numba for an
unbatched fleet of up to :data:`COMPILED_PATH_MAX_N` UAVs when numba is installed, else the
scalar loop up to :data:`SCALAR_PATH_MAX_N`, else numpy. All agree to 1e-9 m.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_core.closed_loop import (
    LoopMode,
    LoopOutputs,
    LoopParams,
    advance_mode,
    closed_loop_rates,
    initial_mode,
    state_rows,
    wrap_heading_state,
)
from sim_core.integrators import rk4_step
from sim_core.kinematics import track_position
from sim_core.metrics import MetricsAccumulator, RunMetrics, spacing_errors

__all__ = [
    "BACKENDS",
    "COMPILED_PATH_MAX_N",
    "SCALAR_PATH_MAX_N",
    "SimResult",
    "TimeSeries",
    "choose_backend",
    "numba_available",
    "simulate",
]

F64 = NDArray[np.float64]
SCALAR_PATH_MAX_N = 16
"""Without numba, unbatched fleets up to this size use the per-UAV scalar loop (numpy overhead dominates)."""
COMPILED_PATH_MAX_N = 1000
"""With numba, ``"auto"`` compiles unbatched fleets up to this size; batches stay on numpy."""
Backend = Literal["auto", "numpy", "scalar", "numba"]
BACKENDS: tuple[Backend, ...] = ("auto", "numpy", "scalar", "numba")


@dataclass
class TimeSeries:
    """Recorded samples, arrays (T, *batch, n) unless noted; angles rad, SI units."""

    t_s: F64
    x_m: F64
    y_m: F64
    heading_rad: F64
    airspeed_mps: F64
    turn_rate_radps: F64
    range_m: F64
    bearing_rad: F64
    estimate_x_mps: F64
    estimate_y_mps: F64
    spacing_error_rad: F64
    """(T, *batch, n-1) chain or (T, *batch, n) ring: the architecture's error signal."""
    target_x_m: F64
    target_y_m: F64
    """(T,) target position."""


@dataclass
class SimResult:
    """Outcome of :func:`simulate`."""

    params: LoopParams
    slot_ids: list[str]
    metrics: list[RunMetrics]
    """One per batch member (flattened batch order); a single run has one."""
    final_state: F64
    """(rows, *batch, n) state at the end: 3 rows (x, y, heading), 7 with adaptation."""
    final_outputs: LoopOutputs
    series: TimeSeries | None = None
    backend: str = "numpy"
    steps: int = 0
    extras: dict[str, float] = field(default_factory=dict)


class _Recorder:
    def __init__(self, every: int):
        self.every = every
        self.rows: dict[str, list[F64]] = {k: [] for k in TimeSeries.__dataclass_fields__}

    def add(self, k: int, t: float, y: F64, out: LoopOutputs, p: LoopParams) -> None:
        if k % self.every:
            return
        r = self.rows
        r["t_s"].append(np.array(t))
        r["x_m"].append(y[0].copy())
        r["y_m"].append(y[1].copy())
        r["heading_rad"].append(y[2].copy())
        r["airspeed_mps"].append(out.airspeed_mps)
        r["turn_rate_radps"].append(out.turn_rate_radps)
        r["range_m"].append(out.range_m)
        r["bearing_rad"].append(out.bearing_rad)
        r["estimate_x_mps"].append(out.estimate_x_mps)
        r["estimate_y_mps"].append(out.estimate_y_mps)
        r["spacing_error_rad"].append(spacing_errors(out.bearing_rad, architecture=p.architecture))
        tx, ty = track_position(t, position_m=p.target_position_m, velocity_mps=p.target_velocity_mps)
        r["target_x_m"].append(np.array(tx))
        r["target_y_m"].append(np.array(ty))

    def series(self) -> TimeSeries:
        return TimeSeries(**{k: np.asarray(np.stack(v)) for k, v in self.rows.items()})


def _with_mode(
    rates_of: Callable[[float, F64, LoopMode], tuple[F64, LoopOutputs]], mode: LoopMode, t: float, y: F64
) -> tuple[F64, LoopOutputs]:
    return rates_of(t, y, mode)


def numba_available() -> bool:
    """True when the compiled kernel can run (numba importable); imports numba on first use."""
    if importlib.util.find_spec("numba") is None:
        return False
    from sim_core.kernel import NUMBA_AVAILABLE

    return NUMBA_AVAILABLE


def _scalar_track(p: LoopParams) -> bool:
    return all(isinstance(v, int | float) for v in (*p.target_position_m, *p.target_velocity_mps))


def choose_backend(backend: str, p: LoopParams, batch: tuple[int, ...], n_uavs: int) -> str:
    """The backend ``simulate`` runs: ``backend`` itself, or the pick of ``"auto"`` (module docstring).

    ValueError for an unknown name, RuntimeError for ``"numba"`` without numba installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "numba" and not numba_available():
        raise RuntimeError("backend 'numba' needs the numba package (pip install numba); use 'numpy' or 'scalar'")
    if backend != "auto":
        return backend
    if not batch and n_uavs <= COMPILED_PATH_MAX_N and _scalar_track(p) and numba_available():
        return "numba"
    return "scalar" if not batch and n_uavs <= SCALAR_PATH_MAX_N else "numpy"


def simulate(
    params: LoopParams,
    initial_states: ArrayLike,
    *,
    duration_s: float,
    dt_s: float = 0.05,
    slot_ids: Sequence[str] | None = None,
    record: bool = True,
    record_every: int = 1,
    backend: Backend = "auto",
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Run the closed loop of ``params`` for ``duration_s`` seconds with RK4 step ``dt_s``.

    ``initial_states``: ``(*batch, n, 3)`` (x m, y m, heading rad; inertial ENU, slot order),
    ``(B, n, 3)`` for a Monte Carlo batch. ``slot_ids`` names the n UAVs in slot order
    (default ``"0"`` … ``"n-1"``). ``progress`` is called with the fraction done (0..1).
    """
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be finite and > 0, got {duration_s}")
    if not (math.isfinite(dt_s) and 0 < dt_s <= 1.0):
        raise ValueError(f"dt_s must be in (0, 1] s, got {dt_s}")
    if record_every < 1:
        raise ValueError(f"record_every must be >= 1, got {record_every}")
    p = params
    s0 = np.asarray(initial_states, dtype=np.float64)
    n_uavs = len(slot_ids) if slot_ids is not None else (s0.shape[-2] if s0.ndim >= 2 else 0)
    if n_uavs < 1 or s0.shape[-2:] != (n_uavs, 3) or not np.all(np.isfinite(s0)):
        raise ValueError(f"initial_states must be finite with shape (..., {n_uavs}, 3), got {s0.shape}")
    batch = s0.shape[:-2]
    y = np.zeros((state_rows(p), *batch, n_uavs))
    y[0], y[1], y[2] = s0[..., 0], s0[..., 1], s0[..., 2]
    chosen = choose_backend(backend, p, batch, n_uavs)
    if chosen == "scalar":
        from sim_core.scalar_loop import scalar_rates

        def rates_of(t: float, yy: F64, mode: LoopMode) -> tuple[F64, LoopOutputs]:
            return scalar_rates(t, yy, mode, p)
    else:

        def rates_of(t: float, yy: F64, mode: LoopMode) -> tuple[F64, LoopOutputs]:
            return closed_loop_rates(t, yy, mode, p)

    mode = initial_mode(0.0, y, p)
    acc = MetricsAccumulator(
        batch,
        n_uavs,
        radius_m=p.radius_m,
        architecture=p.architecture,
        airspeed_limits_mps=(p.airspeed_min_mps, p.airspeed_max_mps),
        turn_rate_max_radps=p.turn_rate_max_radps,
    )
    n_steps = round(duration_s / dt_s)
    if chosen == "numba":
        from sim_core.compiled import run_compiled

        y, out, rows = run_compiled(
            p,
            y,
            mode,
            n_steps=n_steps,
            dt_s=dt_s,
            acc=acc,
            record_every=record_every if record else None,
            progress=progress,
        )
        return _result(p, slot_ids, n_uavs, batch, acc, y, out, TimeSeries(**rows) if rows else None, chosen, n_steps)
    rec = _Recorder(record_every) if record else None
    report_every = max(1, n_steps // 200)
    t = 0.0
    k1, out = rates_of(t, y, mode)
    for k in range(n_steps + 1):
        y, mode, changed = advance_mode(y, mode, out, p)
        if changed:
            k1, out = rates_of(t, y, mode)
        acc.update(
            t, y[0], y[1], out.range_m, out.bearing_rad, out.airspeed_mps, out.turn_rate_radps, out.airspeed_clipped
        )
        if rec is not None:
            rec.add(k, t, y, out, p)
        if k == n_steps:
            break
        y = rk4_step(partial(_with_mode, rates_of, mode), t, y, dt_s, k1)
        y = wrap_heading_state(y)
        t = (k + 1) * dt_s
        k1, out = rates_of(t, y, mode)
        if progress is not None and k % report_every == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    return _result(p, slot_ids, n_uavs, batch, acc, y, out, rec.series() if rec else None, chosen, n_steps)


def _result(
    p: LoopParams,
    slot_ids: Sequence[str] | None,
    n_uavs: int,
    batch: tuple[int, ...],
    acc: MetricsAccumulator,
    y: F64,
    out: LoopOutputs,
    series: TimeSeries | None,
    backend: str,
    n_steps: int,
) -> SimResult:
    idx = [()] if not batch else list(np.ndindex(*batch))
    return SimResult(
        params=p,
        slot_ids=list(slot_ids) if slot_ids is not None else [str(i) for i in range(n_uavs)],
        metrics=[acc.result(i) for i in idx],
        final_state=y,
        final_outputs=out,
        series=series,
        backend=backend,
        steps=n_steps,
    )
