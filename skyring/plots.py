"""What every figure of ``skyring sim --out DIR`` shares (:mod:`skyring.figures`): style, canvas, axes helpers.

:class:`Style` gives each UAV one colour in every figure (by its position in ``spec.uavs``) and
decides whether UAVs get legend entries. :func:`new_figure` makes a :class:`matplotlib.figure.Figure`
on the Agg canvas directly (no global pyplot state, no display); :func:`save_png` writes and clears
it. Plotted lines are decimated to about :data:`MAX_PLOT_POINTS` points: :func:`stride_idx` for
tracks, :func:`envelope_idx` (each bucket's minimum and maximum, so peaks survive) for time series.
"""

from __future__ import annotations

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
from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, SymmetricalLogLocator
from numpy.typing import NDArray

from skyring.offline import SpecRun

__all__ = [
    "DPI",
    "F64",
    "MAX_LEGEND_UAVS",
    "MAX_PLOT_POINTS",
    "IntArray",
    "Style",
    "envelope_idx",
    "legend_outside",
    "new_figure",
    "nice_ceil",
    "num",
    "plain_tick",
    "plot_decimated",
    "ref_line",
    "save_png",
    "shade_band",
    "stride_idx",
    "symlog_y",
    "time_axis",
    "uav_handles",
]

F64 = NDArray[np.float64]
IntArray = NDArray[np.intp]

DPI = 150
MAX_PLOT_POINTS = 4000
"""Upper bound (approximately) on the points drawn per line; the CSV keeps every sample."""
MAX_LEGEND_UAVS = 12
"""Above this many UAVs the per-UAV legend entries are replaced by one note."""


class Style:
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


def new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: Path) -> None:
    try:
        fig.savefig(path, dpi=DPI, format="png", bbox_inches="tight", pad_inches=0.06)
    finally:
        fig.clear()  # drop the artists now; the figure is not registered with pyplot


def stride_idx(T: int, max_points: int = MAX_PLOT_POINTS) -> IntArray:
    """Every k-th sample (and the last), at most about ``max_points``."""
    step = max(1, math.ceil(T / max_points))
    idx = np.arange(0, T, step)
    return idx if idx[-1] == T - 1 else np.append(idx, T - 1)


def envelope_idx(y: F64, max_points: int = MAX_PLOT_POINTS) -> IntArray:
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


def plot_decimated(ax: Axes, t: F64, y: F64, *, colour: str, lw: float) -> None:
    idx = envelope_idx(y)
    ax.plot(t[idx], y[idx], color=colour, lw=lw)


def ref_line(ax: Axes, y: float) -> None:
    """A dashed reference line (limits, true values)."""
    ax.axhline(y, color="0.15", ls="--", lw=1.0)


def shade_band(ax: Axes, half_width: float) -> None:
    """The shaded ±``half_width`` convergence band and the zero line."""
    ax.axhspan(-half_width, half_width, color="0.55", alpha=0.18, lw=0)
    ax.axhline(0.0, color="0.3", lw=0.6)


def legend_outside(ax: Axes, handles: list[Line2D], style: Style) -> Legend:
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


def uav_handles(style: Style) -> list[Line2D]:
    if not style.label_uavs:
        return []
    return [Line2D([], [], color=c, lw=2.0, label=uid) for c, uid in zip(style.colours, style.ids, strict=True)]


def time_axis(ax: Axes, t: F64) -> None:
    ax.set_xlim(float(t[0]), float(t[-1]))
    ax.grid(True, which="major", alpha=0.35)


def num(v: float) -> str:
    """``v`` in ``%g`` with a typographic minus sign."""
    return f"{v:g}".replace("-", "\N{MINUS SIGN}")


def plain_tick(v: float, _pos: object = None) -> str:
    return num(v)


def nice_ceil(v: float) -> float:
    """The smallest of 1, 2, 5 × 10^k that is >= ``v`` (> 0): a round axis limit that gets a tick."""
    k = math.floor(math.log10(v))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0**k >= v * (1 - 1e-12):
            return m * 10.0**k
    return 10.0 ** (k + 1)


def symlog_y(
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
    ax.yaxis.set_major_formatter(FuncFormatter(plain_tick))
    subs = [float(k) for k in range(2, 10)]
    ax.yaxis.set_minor_locator(SymmetricalLogLocator(linthresh=linthresh, base=10.0, subs=subs))
    ax.yaxis.set_minor_formatter(NullFormatter())
