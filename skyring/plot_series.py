"""The time-series figures of ``skyring sim --out DIR`` (seed Figs. 4-6; the adaptive estimates).

* :func:`radius_error_figure` — r − r_d per UAV on a symlog axis with the ±1 m band (Fig. 4);
* :func:`spacing_error_figure` — the architecture's spacing error signals in degrees with the
  ±1° band (Fig. 5);
* :func:`commands_figure` — airspeed and turn-rate commands with their limits (Fig. 6);
* :func:`estimates_figure` — adaptive estimates T̂ against the true T = V_T − W.

Called by :func:`skyring.figures.write_outputs`.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from sim_core.simulate import TimeSeries
from skyring.offline import SpecRun
from skyring.plots import (
    Style,
    legend_outside,
    new_figure,
    nice_ceil,
    num,
    plot_decimated,
    ref_line,
    shade_band,
    symlog_y,
    time_axis,
    uav_handles,
)

__all__ = ["commands_figure", "estimates_figure", "radius_error_figure", "spacing_error_figure"]

_RADIUS_BAND_M = 1.0
_SPACING_BAND_DEG = 1.0
_ANGLE_TICKS_DEG = (0.0, 1.0, 3.0, 10.0, 30.0, 90.0, 180.0)


def radius_error_figure(res: SpecRun, s: TimeSeries, style: Style) -> Figure:
    fig = new_figure(8.6, 4.6)
    ax = fig.add_subplot()
    err = s.range_m - res.spec.standoff_radius_m
    shade_band(ax, _RADIUS_BAND_M)
    for i, c in enumerate(style.colours):
        plot_decimated(ax, s.t_s, err[:, i], colour=c, lw=style.lw)
    lo = -nice_ceil(max(2.0 * _RADIUS_BAND_M, -1.25 * float(np.nanmin(err))))
    hi = nice_ceil(max(2.0 * _RADIUS_BAND_M, 1.25 * float(np.nanmax(err))))
    decades = [_RADIUS_BAND_M * 10.0**k for k in range(int(math.log10(max(-lo, hi) / _RADIUS_BAND_M)) + 1)]
    symlog_y(ax, linthresh=_RADIUS_BAND_M, lo=lo, hi=hi, ticks=decades, limit_ticks=True)
    time_axis(ax, s.t_s)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("r − r$_d$ (m), symlog (linear within ±1 m)")
    band = Line2D([], [], color="0.55", alpha=0.4, lw=8, label=f"±{_RADIUS_BAND_M:g} m")
    legend_outside(ax, [*uav_handles(style), band], style)
    fig.suptitle(f"{res.spec.name}: radius error (r$_d$ = {res.spec.standoff_radius_m:g} m)")
    return fig


def _spacing_labels(res: SpecRun, m: int) -> list[str]:
    ids, n = res.slot_ids, len(res.slot_ids)
    if res.spec.architecture == "ring":
        return [f"gap {ids[i]}→{ids[(i + 1) % n]}" for i in range(m)]
    return [f"$e_{{{i + 1}}}$ ({ids[i]} → {ids[i + 1]})" for i in range(m)]


def spacing_error_figure(res: SpecRun, s: TimeSeries, style: Style) -> Figure:
    fig = new_figure(8.6, 4.6)
    ax = fig.add_subplot()
    err = np.degrees(s.spacing_error_rad)
    m = err.shape[1]
    shade_band(ax, _SPACING_BAND_DEG)
    labels = _spacing_labels(res, m)
    handles: list[Line2D] = []
    for i in range(m):
        c = style.colours[i]  # chain e_i: the follower slot i; ring gap i: slot i
        plot_decimated(ax, s.t_s, err[:, i], colour=c, lw=style.lw)
        if style.label_uavs:
            handles.append(Line2D([], [], color=c, lw=2.0, label=labels[i]))
    lo = max(-180.0, min(-3.0 * _SPACING_BAND_DEG, 1.25 * float(np.nanmin(err))))
    hi = min(180.0, max(3.0 * _SPACING_BAND_DEG, 1.25 * float(np.nanmax(err))))
    symlog_y(ax, linthresh=_SPACING_BAND_DEG, lo=lo, hi=hi, ticks=_ANGLE_TICKS_DEG[1:])
    time_axis(ax, s.t_s)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("spacing error (deg), symlog (linear within ±1°)")
    handles.append(Line2D([], [], color="0.55", alpha=0.4, lw=8, label=f"±{_SPACING_BAND_DEG:g}°"))
    legend_outside(ax, handles, style)
    what = "ring gap errors" if res.spec.architecture == "ring" else "chain errors (follower → the UAV it follows)"
    fig.suptitle(f"{res.spec.name}: spacing, {what}; θ$_d$ = {math.degrees(res.spec.spacing_rad):.4g}°")
    return fig


def commands_figure(res: SpecRun, s: TimeSeries, style: Style) -> Figure:
    spec = res.spec
    fig = new_figure(8.6, 6.4)
    ax_v, ax_w = fig.subplots(2, 1, sharex=True)
    for i, c in enumerate(style.colours):
        plot_decimated(ax_v, s.t_s, s.airspeed_mps[:, i], colour=c, lw=style.lw)
        plot_decimated(ax_w, s.t_s, s.turn_rate_radps[:, i], colour=c, lw=style.lw)
    for v in (spec.airspeed_min_mps, spec.airspeed_max_mps):
        ref_line(ax_v, v)
    ax_v.axhline(spec.nominal_airspeed_mps, color="0.4", ls=":", lw=1.0)
    vmin, vmax = spec.airspeed_min_mps, spec.airspeed_max_mps
    dv = 0.08 * (vmax - vmin)
    ax_v.set_ylim(min(vmin, float(np.nanmin(s.airspeed_mps))) - dv, max(vmax, float(np.nanmax(s.airspeed_mps))) + dv)
    ax_v.set_ylabel("airspeed command u$_1$ (m/s)")
    w = spec.turn_rate_max_radps
    for v in (-w, w):
        ref_line(ax_w, v)
    ax_w.axhline(0.0, color="0.3", lw=0.6)
    ax_w.set_ylim(-1.15 * w, 1.15 * w)
    ax_w.set_ylabel("turn-rate command u$_2$ (rad/s)")
    ax_w.set_xlabel("t (s)")
    for ax in (ax_v, ax_w):
        time_axis(ax, s.t_s)
    handles = [
        *uav_handles(style),
        Line2D([], [], color="0.15", ls="--", lw=1.0, label="limits"),
        Line2D([], [], color="0.4", ls=":", lw=1.0, label=f"nominal v$_0$ = {spec.nominal_airspeed_mps:g} m/s"),
    ]
    legend_outside(ax_v, handles, style)
    fig.suptitle(f"{spec.name}: commands (u$_1$ ∈ [{vmin:g}, {vmax:g}] m/s, |u$_2$| ≤ {w:g} rad/s)")
    return fig


def estimates_figure(res: SpecRun, s: TimeSeries, style: Style) -> Figure:
    spec = res.spec
    true_t = spec.lumped_unknown_mps()
    fig = new_figure(8.6, 6.0)
    axes = fig.subplots(2, 1, sharex=True)
    series = (s.estimate_x_mps, s.estimate_y_mps)
    for k, (ax, est, comp) in enumerate(zip(axes, series, ("x", "y"), strict=True)):
        for i, c in enumerate(style.colours):
            plot_decimated(ax, s.t_s, est[:, i], colour=c, lw=style.lw)
        ref_line(ax, true_t[k])
        ax.set_ylabel(rf"$\hat{{T}}_{comp}$ (m/s)")
        ax.annotate(
            f"true T$_{comp}$ = {num(true_t[k])} m/s",
            xy=(0.99, true_t[k]),
            xycoords=ax.get_yaxis_transform(),
            xytext=(0, 4),
            textcoords="offset points",
            ha="right",
            va="bottom",
            fontsize=8.5,
        )
        time_axis(ax, s.t_s)
    axes[-1].set_xlabel("t (s)")
    ref = Line2D([], [], color="0.15", ls="--", lw=1.0, label="true T = V$_T$ − W")
    legend_outside(axes[0], [*uav_handles(style), ref], style)
    fig.suptitle(
        f"{spec.name}: adaptive estimates of T = ({num(true_t[0])}, {num(true_t[1])}) m/s "
        f"(T* = {spec.adaptive.bound_mps:g}, γ = {spec.adaptive.gamma:g})"
    )
    return fig
