"""The ground-track figure of ``skyring sim --out DIR``: ``trajectories.png`` (seed Figs. 1, 7, 8).

Ground tracks in the inertial ENU frame with start markers, heading arrows, end markers and the
dashed standoff circle; for a moving target also the target path and a second panel in the
target-relative frame. Called by :func:`skyring.figures.write_outputs`.
"""

from __future__ import annotations

import math

from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from sim_core.simulate import TimeSeries
from skyring.offline import SpecRun
from skyring.plots import F64, IntArray, Style, legend_outside, new_figure, num, stride_idx, uav_handles

__all__ = ["trajectories_figure"]


def _is_moving(res: SpecRun) -> bool:
    return any(v != 0.0 for v in res.spec.target.velocity_mps)


def trajectories_figure(res: SpecRun, s: TimeSeries, style: Style) -> Figure:
    rd = res.spec.standoff_radius_m
    T = s.t_s.shape[0]
    idx = stride_idx(T)
    moving = _is_moving(res)
    xs, ys = s.x_m, s.y_m
    if not moving:
        fig = new_figure(7.6, 6.0)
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
            fig = new_figure(10.0, h_top + 4.8 + 1.9)
            ax, ax_rel = fig.subplots(2, 1, height_ratios=[h_top, 4.8])
        else:
            fig = new_figure(13.0, 6.0)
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
            f"V$_T$ = ({num(vt[0])}, {num(vt[1])}) m/s\nW = ({num(w[0])}, {num(w[1])}) m/s",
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
        *uav_handles(style),
        Line2D([], [], marker="o", mfc="white", mec="0.2", ms=7, ls="none", label="start (→ heading)"),
        Line2D([], [], marker="s", color="0.2", ms=6, ls="none", label="end"),
        Line2D([], [], color="k", ls="--", lw=1.0, label=f"standoff circle, r$_d$ = {rd:g} m"),
        *extra,
    ]
    legend_outside(legend_ax, handles, style)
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
    style: Style,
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
