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

Figures use :class:`matplotlib.figure.Figure` with the Agg canvas directly, so no global pyplot
state is created or left behind and no display is needed. Each UAV keeps one colour in every
figure (by its position in ``spec.uavs``). Plotted lines are decimated to about
:data:`MAX_PLOT_POINTS` points, keeping each bucket's minimum and maximum so peaks survive;
the CSV is never decimated.

CSV conventions: SI units and radians as in :class:`~sim_core.simulate.TimeSeries`; ``slot`` is
1-based (slot 1 … n, the chain leader is slot n); ``spacing_error_rad`` is the chain error e_i of
follower slot i (empty for the leader) or the ring gap error of slot i to slot i+1; floats are
written with Python's shortest round-trip ``repr``, so reading them back is exact.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, SymmetricalLogLocator
from numpy.typing import NDArray

from sim_core.simulate import TimeSeries
from skyring.offline import SpecRun

__all__ = ["CSV_COLUMNS", "DPI", "MAX_PLOT_POINTS", "write_outputs"]

F64 = NDArray[np.float64]
IntArray = NDArray[np.intp]

DPI = 150
MAX_PLOT_POINTS = 4000
"""Upper bound (approximately) on the points drawn per line; the CSV keeps every sample."""
MAX_LEGEND_UAVS = 12
"""Above this many UAVs the per-UAV legend entries are replaced by one note."""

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

_RADIUS_BAND_M = 1.0
_SPACING_BAND_DEG = 1.0
_ANGLE_TICKS_DEG = (0.0, 1.0, 3.0, 10.0, 30.0, 90.0, 180.0)


def write_outputs(res: SpecRun, out_dir: Path) -> list[Path]:
    """Write the figures and ``timeseries.csv`` of a single recorded run into ``out_dir``.

    Creates ``out_dir`` (and parents) if needed and overwrites files of the same names.
    Returns the paths written, figures first, the CSV last. Raises ``ValueError`` if ``res``
    has no recorded series or is a batch (Monte Carlo) run, ``OSError`` if writing fails.
    """
    s = _single_run_series(res)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    style = _Style(res)
    figures: list[tuple[str, Figure]] = [("trajectories.png", _trajectories(res, s, style))]
    figures.append(("radius_error.png", _radius_error(res, s, style)))
    if s.x_m.shape[1] > 1:
        figures.append(("spacing_error.png", _spacing_error(res, s, style)))
    figures.append(("commands.png", _commands(res, s, style)))
    if res.spec.adaptive.enabled:
        figures.append(("estimates.png", _estimates(res, s, style)))
    written: list[Path] = []
    for name, fig in figures:
        path = out_dir / name
        _save(fig, path)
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


# --- helpers -------------------------------------------------------------------------------------


def _single_run_series(res: SpecRun) -> TimeSeries:
    s = res.series
    if s is None:
        raise ValueError("write_outputs needs a recorded run: simulate(..., record=True)")
    if s.x_m.ndim != 2:
        raise ValueError(f"write_outputs takes a single run, got series of shape {s.x_m.shape}")
    return s


class _Style:
    """Per-UAV colours and labels shared by every figure of one run (slot order)."""

    def __init__(self, res: SpecRun) -> None:
        listing = {u.id: k for k, u in enumerate(res.spec.uavs)}
        n_all = len(res.spec.uavs)
        if n_all <= 10:
            tab10 = colormaps["tab10"]
            palette = [to_hex(tab10(k)) for k in range(10)]
            self.colours = [palette[listing[uid]] for uid in res.slot_ids]
        else:
            cmap = colormaps["turbo"]
            self.colours = [to_hex(cmap(0.05 + 0.9 * listing[uid] / (n_all - 1))) for uid in res.slot_ids]
        self.ids = list(res.slot_ids)
        self.n = len(self.ids)
        self.label_uavs = self.n <= MAX_LEGEND_UAVS
        self.lw = 1.4 if self.n <= 10 else 0.8


def _figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> None:
    try:
        fig.savefig(path, dpi=DPI, format="png", bbox_inches="tight", pad_inches=0.06)
    finally:
        fig.clear()  # drop the artists now; the figure is not registered with pyplot


def _stride_idx(T: int, max_points: int = MAX_PLOT_POINTS) -> IntArray:
    """Every k-th sample (and the last), at most about ``max_points``."""
    step = max(1, math.ceil(T / max_points))
    idx = np.arange(0, T, step)
    return idx if idx[-1] == T - 1 else np.append(idx, T - 1)


def _envelope_idx(y: F64, max_points: int = MAX_PLOT_POINTS) -> IntArray:
    """Sample indices keeping each bucket's min and max (peaks survive), at most about ``max_points``."""
    T = y.shape[0]
    if max_points >= T:
        return np.arange(T)
    b = math.ceil(T / (max_points // 2))
    m = (T // b) * b
    blocks = np.nan_to_num(y[:m], nan=0.0).reshape(-1, b)
    base = np.arange(0, m, b)
    idx = np.concatenate([base + blocks.argmin(axis=1), base + blocks.argmax(axis=1), np.arange(m, T), [0, T - 1]])
    return np.unique(idx)


def _plot_decimated(ax: Axes, t: F64, y: F64, *, colour: str, lw: float) -> None:
    idx = _envelope_idx(y)
    ax.plot(t[idx], y[idx], color=colour, lw=lw)


def _ref_line(ax: Axes, y: float) -> None:
    """A dashed reference line (limits, true values)."""
    ax.axhline(y, color="0.15", ls="--", lw=1.0)


def _band(ax: Axes, half_width: float) -> None:
    """The shaded ±``half_width`` convergence band and the zero line."""
    ax.axhspan(-half_width, half_width, color="0.55", alpha=0.18, lw=0)
    ax.axhline(0.0, color="0.3", lw=0.6)


def _legend_outside(ax: Axes, handles: list[Line2D], style: _Style) -> Legend:
    """Legend to the right of ``ax`` (never over data; the layout engine makes room for it)."""
    if not style.label_uavs:
        handles = [*handles, Line2D([], [], color="none", label=f"{style.n} UAVs, colour by listing order")]
    return ax.legend(
        handles=handles,
        loc="upper left",
        bbox_to_anchor=(1.015, 1.0),
        borderaxespad=0.0,
        fontsize=9,
        frameon=True,
        handlelength=2.2,
    )


def _uav_handles(style: _Style) -> list[Line2D]:
    if not style.label_uavs:
        return []
    return [Line2D([], [], color=c, lw=2.0, label=uid) for c, uid in zip(style.colours, style.ids, strict=True)]


def _time_axis(ax: Axes, t: F64) -> None:
    ax.set_xlim(float(t[0]), float(t[-1]))
    ax.grid(True, which="major", alpha=0.35)


def _num(v: float) -> str:
    """``v`` in ``%g`` with a typographic minus sign."""
    return f"{v:g}".replace("-", "\N{MINUS SIGN}")


def _plain_tick(v: float, _pos: object = None) -> str:
    return _num(v)


def _nice_ceil(v: float) -> float:
    """The smallest of 1, 2, 5 × 10^k that is >= ``v`` (> 0): a round axis limit that gets a tick."""
    k = math.floor(math.log10(v))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0**k >= v * (1 - 1e-12):
            return m * 10.0**k
    return 10.0 ** (k + 1)


def _symlog_y(
    ax: Axes, *, linthresh: float, lo: float, hi: float, ticks: Sequence[float], limit_ticks: bool = False
) -> None:
    """Symmetric-log y-axis, linear within ±linthresh, plain-number ticks at ±``ticks`` inside [lo, hi].

    ``limit_ticks`` also puts a tick at each axis limit, so the scale is readable beyond the last
    decade. ``linscale = 1/ln 10`` makes the transform continuously differentiable at ±linthresh, so a
    smoothly decaying error does not show a spurious kink where it enters the linear band.
    """
    ax.set_yscale("symlog", linthresh=linthresh, linscale=1.0 / math.log(10.0))
    ax.set_ylim(lo, hi)
    major = {0.0, *(v for v in ticks if v <= hi), *(-v for v in ticks if -v >= lo)}
    if limit_ticks:
        major |= {lo, hi}
    ax.yaxis.set_major_locator(FixedLocator(sorted(major)))
    ax.yaxis.set_major_formatter(FuncFormatter(_plain_tick))
    subs = [float(k) for k in range(2, 10)]
    ax.yaxis.set_minor_locator(SymmetricalLogLocator(linthresh=linthresh, base=10.0, subs=subs))
    ax.yaxis.set_minor_formatter(NullFormatter())


# --- figures -------------------------------------------------------------------------------------


def _is_moving(res: SpecRun) -> bool:
    return any(v != 0.0 for v in res.spec.target.velocity_mps)


def _trajectories(res: SpecRun, s: TimeSeries, style: _Style) -> Figure:
    rd = res.spec.standoff_radius_m
    T = s.t_s.shape[0]
    idx = _stride_idx(T)
    moving = _is_moving(res)
    xs, ys = s.x_m, s.y_m
    if not moving:
        fig = _figure(7.6, 6.0)
        ax = fig.add_subplot()
        _draw_tracks(ax, xs, ys, s.heading_rad, idx, (float(s.target_x_m[-1]), float(s.target_y_m[-1])), rd, style)
        ax.plot([s.target_x_m[-1]], [s.target_y_m[-1]], marker="*", ms=12, color="k", ls="none")
        ax.set_title("inertial frame (ENU)", fontsize=10)
        extra = [Line2D([], [], marker="*", ms=10, color="k", ls="none", label="target")]
        legend_ax = ax
    else:
        tx, ty = s.target_x_m, s.target_y_m
        span_x = float(max(xs.max(), tx.max()) - min(xs.min(), tx.min()))
        span_y = float(max(ys.max(), ty.max()) - min(ys.min(), ty.min()))
        wide = span_x > 2.2 * max(span_y, 1.0)
        if wide:  # inertial strip on top, relative frame below
            # constrained layout applies height ratios to the axes themselves (≈ 7.9 in wide)
            h_top = min(5.0, max(0.8, 7.9 * 1.1 * span_y / span_x))
            fig = _figure(10.0, h_top + 4.8 + 1.9)
            ax, ax_rel = fig.subplots(2, 1, height_ratios=[h_top, 4.8])
        else:
            fig = _figure(13.0, 6.0)
            ax, ax_rel = fig.subplots(1, 2)
        _draw_tracks(ax, xs, ys, s.heading_rad, idx, (float(tx[-1]), float(ty[-1])), rd, style)
        ax.plot(tx[idx], ty[idx], color="k", lw=1.2, ls="-", alpha=0.8)
        ax.plot([tx[0]], [ty[0]], marker="P", ms=9, color="k", ls="none")
        ax.plot([tx[-1]], [ty[-1]], marker="*", ms=12, color="k", ls="none")
        ax.set_title("inertial frame (ENU); circle at the final target position", fontsize=10)
        _draw_tracks(ax_rel, xs - tx[:, None], ys - ty[:, None], s.heading_rad, idx, (0.0, 0.0), rd, style)
        ax_rel.plot([0.0], [0.0], marker="*", ms=12, color="k", ls="none")
        ax_rel.set_title("target-relative frame", fontsize=10)
        legend_ax = ax_rel
        ax_rel.set_xlabel("x − x$_T$ (m)")
        ax_rel.set_ylabel("y − y$_T$ (m)")
        vt, w = res.spec.target.velocity_mps, res.spec.wind_mps
        ax_rel.text(
            0.02,
            0.02,
            f"V$_T$ = ({_num(vt[0])}, {_num(vt[1])}) m/s\nW = ({_num(w[0])}, {_num(w[1])}) m/s",
            transform=ax_rel.transAxes,
            fontsize=8.5,
            va="bottom",
            ha="left",
            bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.7", "alpha": 0.9},
        )
        extra = [
            Line2D([], [], color="k", lw=1.2, label="target path"),
            Line2D([], [], marker="P", ms=8, color="k", ls="none", label="target start"),
            Line2D([], [], marker="*", ms=10, color="k", ls="none", label="target (final; origin of relative frame)"),
        ]
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    handles = [
        *_uav_handles(style),
        Line2D([], [], marker="o", mfc="white", mec="0.2", ms=7, ls="none", label="start (→ heading)"),
        Line2D([], [], marker="s", color="0.2", ms=6, ls="none", label="end"),
        Line2D([], [], color="k", ls="--", lw=1.0, label=f"standoff circle, r$_d$ = {rd:g} m"),
        *extra,
    ]
    _legend_outside(legend_ax, handles, style)
    fleet = "single UAV" if style.n == 1 else f"{res.spec.architecture}, n = {style.n}"
    fig.suptitle(f"{res.spec.name}: ground tracks ({fleet})")
    return fig


def _draw_tracks(
    ax: Axes,
    x: F64,
    y: F64,
    heading: F64,
    idx: IntArray,
    centre: tuple[float, float],
    rd: float,
    style: _Style,
) -> None:
    """Tracks (T, n), start marker with heading arrow, end marker, dashed standoff circle at ``centre``."""
    ax.add_patch(Circle(centre, rd, fill=False, ls="--", lw=1.0, ec="k", zorder=3))
    lo_x = min(float(x.min()), centre[0] - rd)
    hi_x = max(float(x.max()), centre[0] + rd)
    lo_y = min(float(y.min()), centre[1] - rd)
    hi_y = max(float(y.max()), centre[1] + rd)
    arrow = 0.06 * max(hi_x - lo_x, hi_y - lo_y)
    tips: list[tuple[float, float]] = []
    for i, c in enumerate(style.colours):
        ax.plot(x[idx, i], y[idx, i], color=c, lw=style.lw, zorder=2)
        x0, y0, h0 = float(x[0, i]), float(y[0, i]), float(heading[0, i])
        tip = (x0 + arrow * math.cos(h0), y0 + arrow * math.sin(h0))
        tips.append(tip)
        ax.annotate(
            "",
            xy=tip,
            xytext=(x0, y0),
            arrowprops={"arrowstyle": "-|>", "color": c, "lw": 1.4, "shrinkA": 0, "shrinkB": 0},
            zorder=4,
        )
        ax.plot([x0], [y0], marker="o", mfc="white", mec=c, mew=1.6, ms=7, ls="none", zorder=5)
        ax.plot([x[-1, i]], [y[-1, i]], marker="s", color=c, mec="k", mew=0.5, ms=6, ls="none", zorder=5)
    ax.update_datalim(tips)  # arrow heads are not data; keep them inside the axes
    ax.margins(0.04)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.35)


def _radius_error(res: SpecRun, s: TimeSeries, style: _Style) -> Figure:
    fig = _figure(8.6, 4.6)
    ax = fig.add_subplot()
    err = s.range_m - res.spec.standoff_radius_m
    _band(ax, _RADIUS_BAND_M)
    for i, c in enumerate(style.colours):
        _plot_decimated(ax, s.t_s, err[:, i], colour=c, lw=style.lw)
    lo = -_nice_ceil(max(2.0 * _RADIUS_BAND_M, -1.25 * float(np.nanmin(err))))
    hi = _nice_ceil(max(2.0 * _RADIUS_BAND_M, 1.25 * float(np.nanmax(err))))
    decades = [_RADIUS_BAND_M * 10.0**k for k in range(int(math.log10(max(-lo, hi) / _RADIUS_BAND_M)) + 1)]
    _symlog_y(ax, linthresh=_RADIUS_BAND_M, lo=lo, hi=hi, ticks=decades, limit_ticks=True)
    _time_axis(ax, s.t_s)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("r − r$_d$ (m), symlog (linear within ±1 m)")
    band = Line2D([], [], color="0.55", alpha=0.4, lw=8, label=f"±{_RADIUS_BAND_M:g} m")
    _legend_outside(ax, [*_uav_handles(style), band], style)
    fig.suptitle(f"{res.spec.name}: radius error (r$_d$ = {res.spec.standoff_radius_m:g} m)")
    return fig


def _spacing_labels(res: SpecRun, m: int) -> list[str]:
    ids, n = res.slot_ids, len(res.slot_ids)
    if res.spec.architecture == "ring":
        return [f"gap {ids[i]}→{ids[(i + 1) % n]}" for i in range(m)]
    return [f"$e_{{{i + 1}}}$ ({ids[i]} → {ids[i + 1]})" for i in range(m)]


def _spacing_error(res: SpecRun, s: TimeSeries, style: _Style) -> Figure:
    fig = _figure(8.6, 4.6)
    ax = fig.add_subplot()
    err = np.degrees(s.spacing_error_rad)
    m = err.shape[1]
    _band(ax, _SPACING_BAND_DEG)
    labels = _spacing_labels(res, m)
    handles: list[Line2D] = []
    for i in range(m):
        c = style.colours[i]  # chain e_i: the follower slot i; ring gap i: slot i
        _plot_decimated(ax, s.t_s, err[:, i], colour=c, lw=style.lw)
        if style.label_uavs:
            handles.append(Line2D([], [], color=c, lw=2.0, label=labels[i]))
    lo = max(-180.0, min(-3.0 * _SPACING_BAND_DEG, 1.25 * float(np.nanmin(err))))
    hi = min(180.0, max(3.0 * _SPACING_BAND_DEG, 1.25 * float(np.nanmax(err))))
    _symlog_y(ax, linthresh=_SPACING_BAND_DEG, lo=lo, hi=hi, ticks=_ANGLE_TICKS_DEG[1:])
    _time_axis(ax, s.t_s)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("spacing error (deg), symlog (linear within ±1°)")
    handles.append(Line2D([], [], color="0.55", alpha=0.4, lw=8, label=f"±{_SPACING_BAND_DEG:g}°"))
    _legend_outside(ax, handles, style)
    what = "ring gap errors" if res.spec.architecture == "ring" else "chain errors (follower → the UAV it follows)"
    fig.suptitle(f"{res.spec.name}: spacing, {what}; θ$_d$ = {math.degrees(res.spec.spacing_rad):.4g}°")
    return fig


def _commands(res: SpecRun, s: TimeSeries, style: _Style) -> Figure:
    spec = res.spec
    fig = _figure(8.6, 6.4)
    ax_v, ax_w = fig.subplots(2, 1, sharex=True)
    for i, c in enumerate(style.colours):
        _plot_decimated(ax_v, s.t_s, s.airspeed_mps[:, i], colour=c, lw=style.lw)
        _plot_decimated(ax_w, s.t_s, s.turn_rate_radps[:, i], colour=c, lw=style.lw)
    for v in (spec.airspeed_min_mps, spec.airspeed_max_mps):
        _ref_line(ax_v, v)
    ax_v.axhline(spec.nominal_airspeed_mps, color="0.4", ls=":", lw=1.0)
    vmin, vmax = spec.airspeed_min_mps, spec.airspeed_max_mps
    dv = 0.08 * (vmax - vmin)
    ax_v.set_ylim(min(vmin, float(np.nanmin(s.airspeed_mps))) - dv, max(vmax, float(np.nanmax(s.airspeed_mps))) + dv)
    ax_v.set_ylabel("airspeed command u$_1$ (m/s)")
    w = spec.turn_rate_max_radps
    for v in (-w, w):
        _ref_line(ax_w, v)
    ax_w.axhline(0.0, color="0.3", lw=0.6)
    ax_w.set_ylim(-1.15 * w, 1.15 * w)
    ax_w.set_ylabel("turn-rate command u$_2$ (rad/s)")
    ax_w.set_xlabel("t (s)")
    for ax in (ax_v, ax_w):
        _time_axis(ax, s.t_s)
    handles = [
        *_uav_handles(style),
        Line2D([], [], color="0.15", ls="--", lw=1.0, label="limits"),
        Line2D([], [], color="0.4", ls=":", lw=1.0, label=f"nominal v$_0$ = {spec.nominal_airspeed_mps:g} m/s"),
    ]
    _legend_outside(ax_v, handles, style)
    fig.suptitle(f"{spec.name}: commands (u$_1$ ∈ [{vmin:g}, {vmax:g}] m/s, |u$_2$| ≤ {w:g} rad/s)")
    return fig


def _estimates(res: SpecRun, s: TimeSeries, style: _Style) -> Figure:
    spec = res.spec
    true_t = spec.lumped_unknown_mps()
    fig = _figure(8.6, 6.0)
    axes = fig.subplots(2, 1, sharex=True)
    series = (s.estimate_x_mps, s.estimate_y_mps)
    for k, (ax, est, comp) in enumerate(zip(axes, series, ("x", "y"), strict=True)):
        for i, c in enumerate(style.colours):
            _plot_decimated(ax, s.t_s, est[:, i], colour=c, lw=style.lw)
        _ref_line(ax, true_t[k])
        ax.set_ylabel(rf"$\hat{{T}}_{comp}$ (m/s)")
        ax.annotate(
            f"true T$_{comp}$ = {_num(true_t[k])} m/s",
            xy=(0.99, true_t[k]),
            xycoords=ax.get_yaxis_transform(),
            xytext=(0, 4),
            textcoords="offset points",
            ha="right",
            va="bottom",
            fontsize=8.5,
        )
        _time_axis(ax, s.t_s)
    axes[-1].set_xlabel("t (s)")
    ref = Line2D([], [], color="0.15", ls="--", lw=1.0, label="true T = V$_T$ − W")
    _legend_outside(axes[0], [*_uav_handles(style), ref], style)
    fig.suptitle(
        f"{spec.name}: adaptive estimates of T = ({_num(true_t[0])}, {_num(true_t[1])}) m/s "
        f"(T* = {spec.adaptive.bound_mps:g}, γ = {spec.adaptive.gamma:g})"
    )
    return fig
