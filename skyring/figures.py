"""Paper figures and the CSV time series of one simulated run (``skyring sim --out DIR``, DESIGN §8).

:func:`write_outputs` turns a recorded :class:`~skyring.offline.SpecRun` into

* ``trajectories.png`` — ground tracks in the inertial ENU frame (seed Figs. 1, 7, 8); for a moving
  target also the target path and a second panel in the target-relative frame;
* ``radius_error.png`` — r − r_d per UAV on a symlog axis with the ±1 m band (seed Fig. 4);
* ``spacing_error.png`` — the architecture's spacing error signals in degrees with the ±1° band
  (seed Fig. 5; not written for a single UAV);
* ``commands.png`` — airspeed and turn-rate commands with their limits (seed Fig. 6);
* ``estimates.png`` — adaptive estimates T̂ against the true T = V_T − W (only when adaptive);
* ``timeseries.csv`` — every recorded sample, long format, one row per (sample, UAV).

The ground tracks are drawn by :mod:`skyring.plot_tracks`, the time series by
:mod:`skyring.plot_series`, both on the shared style and helpers of :mod:`skyring.plots` (Agg
canvas, no pyplot state, one colour per UAV in every figure, lines decimated to about
:data:`MAX_PLOT_POINTS` points with peaks kept); the CSV is never decimated.

CSV conventions: SI units and radians as in :class:`~sim_core.simulate.TimeSeries`; ``slot`` is
1-based (slot 1 … n, the chain leader is slot n); ``spacing_error_rad`` is the chain error e_i of
follower slot i (empty for the leader) or the ring gap error of slot i to slot i+1; floats are
written with Python's shortest round-trip ``repr``, so reading them back is exact.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from sim_core.simulate import TimeSeries
from skyring.offline import SpecRun
from skyring.plot_series import commands_figure, estimates_figure, radius_error_figure, spacing_error_figure
from skyring.plot_tracks import trajectories_figure
from skyring.plots import DPI, F64, MAX_PLOT_POINTS, Style, save_png

__all__ = ["CSV_COLUMNS", "DPI", "MAX_PLOT_POINTS", "write_outputs"]

CSV_COLUMNS: tuple[str, ...] = (
    "t_s",
    "uav_id",
    "slot",
    "x_m",
    "y_m",
    "heading_rad",
    "airspeed_mps",
    "turn_rate_radps",
    "range_m",
    "bearing_rad",
    "radius_error_m",
    "spacing_error_rad",
    "estimate_x_mps",
    "estimate_y_mps",
    "target_x_m",
    "target_y_m",
)


def write_outputs(res: SpecRun, out_dir: Path) -> list[Path]:
    """Write the figures and ``timeseries.csv`` of a single recorded run into ``out_dir``.

    Creates ``out_dir`` (and parents) if needed and overwrites files of the same names.
    Returns the paths written, figures first, the CSV last. Raises ``ValueError`` if ``res``
    has no recorded series or is a batch (Monte Carlo) run, ``OSError`` if writing fails.
    """
    s = _single_run_series(res)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    style = Style(res)
    figures: list[tuple[str, Figure]] = [("trajectories.png", trajectories_figure(res, s, style))]
    figures.append(("radius_error.png", radius_error_figure(res, s, style)))
    if s.x_m.shape[1] > 1:
        figures.append(("spacing_error.png", spacing_error_figure(res, s, style)))
    figures.append(("commands.png", commands_figure(res, s, style)))
    if res.spec.adaptive.enabled:
        figures.append(("estimates.png", estimates_figure(res, s, style)))
    written: list[Path] = []
    for name, fig in figures:
        path = out_dir / name
        save_png(fig, path)
        written.append(path)
    path = out_dir / "timeseries.csv"
    write_csv(res, path)
    written.append(path)
    return written


def write_csv(res: SpecRun, path: Path) -> None:
    """Write the long-format CSV (:data:`CSV_COLUMNS`) of a single recorded run to ``path``."""
    s = _single_run_series(res)
    T, n = s.x_m.shape

    def flat(a: F64) -> list[float]:
        values: list[float] = np.ascontiguousarray(a, dtype=np.float64).reshape(T * n).tolist()
        return values

    spacing = np.full((T, n), np.nan)
    m = s.spacing_error_rad.shape[1]
    spacing[:, :m] = s.spacing_error_rad  # chain: slots 1..n-1; ring: all n
    spacing_col: list[float | None] = list(flat(spacing))
    if m < n:
        for slot in range(m, n):  # the chain leader has no error signal
            spacing_col[slot::n] = [None] * T
    columns: list[Sequence[object]] = [
        np.repeat(s.t_s, n).tolist(),
        res.slot_ids * T,
        list(range(1, n + 1)) * T,
        flat(s.x_m),
        flat(s.y_m),
        flat(s.heading_rad),
        flat(s.airspeed_mps),
        flat(s.turn_rate_radps),
        flat(s.range_m),
        flat(s.bearing_rad),
        flat(s.range_m - res.spec.standoff_radius_m),
        spacing_col,
        flat(s.estimate_x_mps),
        flat(s.estimate_y_mps),
        np.repeat(s.target_x_m, n).tolist(),
        np.repeat(s.target_y_m, n).tolist(),
    ]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        w.writerows(zip(*columns, strict=True))


def _single_run_series(res: SpecRun) -> TimeSeries:
    s = res.series
    if s is None:
        raise ValueError("write_outputs needs a recorded run: simulate(..., record=True)")
    if s.x_m.ndim != 2:
        raise ValueError(f"write_outputs takes a single run, got series of shape {s.x_m.shape}")
    return s
