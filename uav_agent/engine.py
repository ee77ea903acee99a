"""Steps the vehicles of one agent host on their mission clocks (no I/O).

Vehicles that fly the same mission are stepped together as one vectorised batch, but each
one's spacing term is computed from *its own* neighbour samples (sim_core.onboard), so the
result is the same as K separate onboard computers. Controller ticks sit on a fixed
mission-time grid ``k * control_dt_s``; between ticks the commands are held and the plant
moves along its exact arc (sim_core.kinematics). Pure logic: the host does the I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim_core.angles import wrap
from sim_core.closed_loop import LoopMode, LoopParams, initial_mode, state_rows
from sim_core.guidance import desired_heading, desired_heading_rate
from sim_core.heading import heading_rate_command
from sim_core.kinematics import track_position, unicycle_hold_step
from sim_core.onboard import LocalSpacing, Track, initial_gaps, onboard_tick
from uav_agent.vehicle import Sample, Vehicle

__all__ = ["EngineConfig", "EngineStats", "advance"]

MAX_CATCH_UP_TICKS = 400
"""A vehicle further behind than this skips ahead (counted as missed ticks) instead of spiralling."""
_FAR_NS = 3600 * 10**9
"""What :func:`advance` returns beyond ``now_ns`` when no vehicle has anything due."""


@dataclass(frozen=True)
class EngineConfig:
    """Rates in mission time (DESIGN §7) and the staleness limit in wall seconds."""

    control_dt_s: float = 0.05
    publish_dt_s: float = 0.1
    stale_wall_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("control_dt_s", "publish_dt_s", "stale_wall_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass
class EngineStats:
    """Counters of one host's engine."""

    ticks: int = 0
    missed_ticks: int = 0
    skipped_ticks: int = 0
    batches: int = 0


def _sample_track(samples: list[Sample | None], fallback: tuple[float, float]) -> Track:
    """The samples as a Track (5 x k); a missing one is ``fallback`` at rest at t = 0."""
    none = (*fallback, 0.0, 0.0, 0.0)
    rows = [none if s is None else (s.x_m, s.y_m, s.vx_mps, s.vy_mps, s.t_s) for s in samples]
    arr = np.array(rows, dtype=float).reshape(len(rows), 5).T  # one conversion, not k row writes
    return Track(arr[0], arr[1], arr[2], arr[3], arr[4])


def _fresh(s: Sample | None, mono_s: float, cfg: EngineConfig) -> bool:
    return s is not None and mono_s - s.received_mono_s <= cfg.stale_wall_s


def _target_arrays(vs: Sequence[Vehicle], p: LoopParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each vehicle's own target track, back-projected to mission time 0 (constant velocity)."""
    px, py, vx, vy = (np.empty(len(vs)) for _ in range(4))
    for i, v in enumerate(vs):
        tgt = v.target
        if tgt is None:  # the assigned (declared) track is the prior until a sample arrives
            assert v.mission is not None
            c = v.mission.control
            (px[i], py[i]), (vx[i], vy[i]) = c.target_position_m, c.target_velocity_mps
        else:
            px[i], py[i] = track_position(
                0.0, position_m=(tgt.x_m, tgt.y_m), velocity_mps=(tgt.vx_mps, tgt.vy_mps), t0_s=tgt.t_s
            )
            vx[i], vy[i] = tgt.vx_mps, tgt.vy_mps
    return px, py, vx, vy


def _tick_tracking(vs: Sequence[Vehicle], t: float, mono_s: float, cfg: EngineConfig) -> None:
    """One controller tick for vehicles of one mission (CONTROL_SPEC §2–§9 via sim_core.onboard)."""
    first = vs[0].mission
    assert first is not None
    px, py, tvx, tvy = _target_arrays(vs, first.params)
    p = LoopParams(**{**first.params.__dict__, "target_position_m": (px, py), "target_velocity_mps": (tvx, tvy)})
    k = len(vs)
    rows = state_rows(p)
    # one conversion of a list of rows, not numpy item writes per vehicle
    if rows > 3:
        y = np.array([(v.x_m, v.y_m, v.heading_rad, *v.estimator) for v in vs], dtype=float).T
    else:
        y = np.array([(v.x_m, v.y_m, v.heading_rad) for v in vs], dtype=float).T
    if y.shape != (rows, k):
        raise ValueError(f"vehicle state rows {y.shape[0]} != the loop's {rows}")
    ref = np.array([v.theta_ref_rad for v in vs])
    new = np.isnan(ref)
    mode = LoopMode(
        theta_ref_rad=ref,
        adapting=np.array([v.adapting for v in vs]),
        loiter_phase=np.array([v.loiter_phase for v in vs], dtype=np.int8),
        loiter_sign=np.array([v.loiter_sign for v in vs]),
    )
    if new.any():  # (re)started vehicles: bearing reference and loiter phase from their state now
        fresh = initial_mode(t, y, p)
        mode = LoopMode(
            theta_ref_rad=np.where(new, fresh.theta_ref_rad, ref),
            adapting=mode.adapting,
            loiter_phase=np.where(new, fresh.loiter_phase, mode.loiter_phase).astype(np.int8),
            loiter_sign=np.where(new, fresh.loiter_sign, mode.loiter_sign),
        )
    spacing, needs = _local_spacing(vs, p, t, mono_s, cfg, mode.theta_ref_rad)
    y2, mode2, out = onboard_tick(t, y, mode, p, spacing, cfg.control_dt_s)
    err = spacing.spacing_error_rad(t, out.bearing_rad, out.range_m**2)
    # range and bearing of the new state (t + dt), the instant the published state refers to
    t1 = t + cfg.control_dt_s
    tx1, ty1 = track_position(t1, position_m=(px, py), velocity_mps=(tvx, tvy))
    rx, ry = y2[0] - tx1, y2[1] - ty1
    range1 = np.hypot(rx, ry)
    bearing1 = out.bearing_rad + wrap(np.arctan2(ry, rx) - out.bearing_rad)
    # write back through Python lists (one conversion per array, not one numpy scalar per field)
    xs, ys, psis = y2[0].tolist(), y2[1].tolist(), y2[2].tolist()
    est = y2[3:].T.tolist() if rows > 3 else None
    adapting, phase = mode2.adapting.tolist(), mode2.loiter_phase.tolist()
    sign, theta1 = mode2.loiter_sign.tolist(), mode2.theta_ref_rad.tolist()
    u1, u2 = out.airspeed_mps.tolist(), out.turn_rate_radps.tolist()
    ex, ey = out.estimate_x_mps.tolist(), out.estimate_y_mps.tolist()
    ranges, bearings, errs = range1.tolist(), bearing1.tolist(), err.tolist()
    active = spacing.active.tolist()
    degraded = (needs & ~spacing.active).tolist()
    ring = first.params.architecture == "ring"
    gp, gn = spacing.gap_prev_rad.tolist(), spacing.gap_next_rad.tolist()
    for i, v in enumerate(vs):
        v.x_m, v.y_m, v.heading_rad = xs[i], ys[i], psis[i]
        if est is not None:
            v.estimator = est[i]
        v.adapting = adapting[i]
        v.loiter_phase = phase[i]
        v.loiter_sign = sign[i]
        v.theta_ref_rad = theta1[i]
        v.airspeed_mps = u1[i]
        v.turn_rate_radps = u2[i]
        v.estimate_mps = (ex[i], ey[i])
        v.range_m, v.bearing_rad = ranges[i], bearings[i]
        v.degraded = degraded[i]
        v.spacing_error_rad = errs[i]
        if ring and active[i]:
            # only initialised gaps are kept: a vehicle that has not heard both neighbours yet
            # keeps NaN, so it adopts the assignment's representatives once it does (§9.2)
            v.gap_prev_rad, v.gap_next_rad = gp[i], gn[i]


def _local_spacing(
    vs: Sequence[Vehicle], p: LoopParams, t: float, mono_s: float, cfg: EngineConfig, theta: np.ndarray
) -> tuple[LocalSpacing, np.ndarray]:
    """Each vehicle's spacing law from its own neighbour samples; (spacing, needs-neighbours mask)."""
    first = vs[0].mission
    assert first is not None
    k = len(vs)
    fallback = (math.nan, math.nan)
    if first.params.architecture == "chain":
        ahead = [v.neighbours.get(v.mission.ahead_id) if v.mission and v.mission.ahead_id else None for v in vs]
        needs = np.array([bool(v.mission and v.mission.ahead_id) for v in vs])
        active = np.array([_fresh(s, mono_s, cfg) for s in ahead]) & needs
        track = _sample_track(ahead, fallback)
        track.x_m = np.where(active, track.x_m, 0.0)
        track.y_m = np.where(active, track.y_m, 0.0)
        return LocalSpacing(p, "chain", active=active, ahead=track), needs
    prev_s: list[Sample | None] = []
    next_s: list[Sample | None] = []
    needs_l: list[bool] = []
    active_l: list[bool] = []
    gp_l: list[float] = []
    gn_l: list[float] = []
    for v in vs:  # one pass over the vehicles
        ids = v.mission.ring_ids if v.mission else None
        a = v.neighbours.get(ids[0]) if ids else None
        b = v.neighbours.get(ids[1]) if ids else None
        prev_s.append(a)
        next_s.append(b)
        needs_l.append(ids is not None)
        active_l.append(ids is not None and _fresh(a, mono_s, cfg) and _fresh(b, mono_s, cfg))
        gp_l.append(v.gap_prev_rad)
        gn_l.append(v.gap_next_rad)
    needs = np.array(needs_l, dtype=bool)
    active = np.array(active_l, dtype=bool)
    prev, nxt = _sample_track(prev_s, (0.0, 0.0)), _sample_track(next_s, (0.0, 0.0))
    gp = np.array(gp_l, dtype=float)
    gn = np.array(gn_l, dtype=float)
    sp = LocalSpacing(p, "ring", active=active, prev=prev, nxt=nxt, gap_prev_rad=np.zeros(k), gap_next_rad=np.zeros(k))
    init = np.isnan(gp) | np.isnan(gn)
    if init.any():
        # first samples after (re)assignment: the assignment's representatives, else [0, 2 pi) (§9.2)
        raw_p, raw_n, _, _ = sp.gaps(t, theta)
        given_p = np.array(
            [v.mission.gap_prev_rad if v.mission and v.mission.gap_prev_rad is not None else math.nan for v in vs]
        )
        given_n = np.array(
            [v.mission.gap_next_rad if v.mission and v.mission.gap_next_rad is not None else math.nan for v in vs]
        )
        pick_p = np.where(np.isnan(given_p), initial_gaps(raw_p), given_p + wrap(raw_p - np.nan_to_num(given_p)))
        pick_n = np.where(np.isnan(given_n), initial_gaps(raw_n), given_n + wrap(raw_n - np.nan_to_num(given_n)))
        can = init & active
        gp = np.where(can, pick_p, gp)
        gn = np.where(can, pick_n, gn)
    sp.gap_prev_rad = np.nan_to_num(gp)
    sp.gap_next_rad = np.nan_to_num(gn)
    sp.active = active & ~np.isnan(gp) & ~np.isnan(gn)
    for v, p_rad, n_rad in zip(vs, gp.tolist(), gn.tolist(), strict=True):
        v.gap_prev_rad, v.gap_next_rad = p_rad, n_rad
    return sp, needs


def _tick_free(vs: Sequence[Vehicle], dt: float) -> None:
    """Loiter (idle, assigned, hold, released) or fly home (return)."""
    x = np.array([v.x_m for v in vs])
    y = np.array([v.y_m for v in vs])
    psi = np.array([v.heading_rad for v in vs])
    u1 = np.array([v.cruise_mps for v in vs])
    wmax = np.array([v.turn_rate_max_radps for v in vs])
    u2 = wmax.copy()  # minimum-radius CCW loiter circle
    ret = np.array([v.mode == "return" for v in vs])
    if ret.any():
        hx = np.array([v.home_m[0] for v in vs])
        hy = np.array([v.home_m[1] for v in vs])
        rd = np.array([v.home_radius_m for v in vs])
        wx = np.array([v.wind_mps[0] for v in vs])
        wy = np.array([v.wind_mps[1] for v in vs])
        gain = np.array([v.heading_gain_per_s for v in vs])
        rx, ry = x - hx, y - hy
        psi_d = desired_heading(rx, ry, radius_m=rd)
        rate = desired_heading_rate(rx, ry, u1 * np.cos(psi) + wx, u1 * np.sin(psi) + wy, radius_m=rd)
        # heading law of §6 with each vehicle's own gain and turn-rate limit
        home_u2 = heading_rate_command(psi, psi_d, rate, gain_per_s=gain, turn_rate_max_radps=wmax)
        u2 = np.where(ret, home_u2, u2)
    wind_x = np.array([v.wind_mps[0] for v in vs])
    wind_y = np.array([v.wind_mps[1] for v in vs])
    # exact held-command arcs for all at once (the wind enters as a drift, so pass it per vehicle)
    nx, ny, npsi = unicycle_hold_step(x, y, psi, u1, u2, dt, wind_mps=(0.0, 0.0))
    nx, ny = nx + wind_x * dt, ny + wind_y * dt
    npsi = npsi - 2 * math.pi * np.round(npsi / (2 * math.pi))
    for i, v in enumerate(vs):
        v.x_m, v.y_m, v.heading_rad = float(nx[i]), float(ny[i]), float(npsi[i])
        v.airspeed_mps, v.turn_rate_radps = float(u1[i]), float(u2[i])
        v.degraded = False


def _maybe_publish(v: Vehicle, cfg: EngineConfig, on_due: Callable[[Vehicle], None]) -> None:
    if v.t_s + 1e-9 >= v.next_publish_t_s:
        on_due(v)
        v.next_publish_t_s = (math.floor(v.t_s / cfg.publish_dt_s + 1e-9) + 1) * cfg.publish_dt_s


QUIET_EARLY_NS = 1000
"""A vehicle's quiet time ends this much before its next tick or publish is due (rounding never makes
the engine skip a vehicle with something due; looking a little early only finds nothing to do)."""


def _quiet_until_ns(v: Vehicle, cfg: EngineConfig) -> int:
    """Wall time (UNIX ns) before which :func:`advance` has nothing to do for ``v`` as it is now: its
    next tick, or for a parked vehicle its next publish instant (and mission time 0 if it tracks)."""
    if v.parked:
        t = min(v.next_publish_t_s, 0.0) if v.mode == "tracking" else v.next_publish_t_s
    else:
        t = v.t_s + cfg.control_dt_s
    return v.t0_ns + int(t / v.time_scale * 1e9) - QUIET_EARLY_NS


def advance(
    vehicles: Sequence[Vehicle],
    now_ns: int,
    mono_s: float,
    cfg: EngineConfig,
    stats: EngineStats,
    on_due: Callable[[Vehicle], None],
) -> int:
    """Step every vehicle up to its mission time at wall time now_ns.

    ``on_due(v)`` is called whenever a vehicle's state is due for publishing (every
    ``publish_dt_s`` of mission time, on the grid, also while catching up), with the vehicle
    as it is at that grid time — right after the tick that brought it there, so a host that
    publishes from ``on_due`` sends each mission's states as soon as they are computed.

    Vehicles are batched by what they have in common for the whole call: a tracking vehicle
    by (mission, tick time, ticks to run), every other one by its ticks to run; a batch runs its
    ticks one after another (one pass over the vehicles, not one per catch-up tick). Each
    vehicle's numbers are computed elementwise, so the batching changes nothing but the order of
    the ``on_due`` calls.

    A vehicle is looked at only from its :attr:`~uav_agent.vehicle.Vehicle.quiet_until_ns` on (set
    here, reset by a command): missions on their own clocks tick in phases of their own, and a call
    for one phase no longer walks every other vehicle of the host (measured with 1000 vehicles in 5
    missions: 100 calls a second). Returns the earliest wall time (UNIX ns) at which any of
    ``vehicles`` has something due (a far future when none has).
    """
    dt = cfg.control_dt_s
    batches: dict[tuple[str, str, int, int] | tuple[str, int], list[Vehicle]] = {}
    woken: list[Vehicle] = []
    next_due_ns = now_ns + _FAR_NS
    for v in vehicles:
        quiet = v.quiet_until_ns
        if now_ns < quiet:  # nothing due: no tick, no publish, nothing to update
            if quiet < next_due_ns:
                next_due_ns = quiet
            continue
        woken.append(v)
        # publish instants sit on the k * publish_dt_s grid of each vehicle's clock
        v.next_publish_t_s = math.ceil(v.next_publish_t_s / cfg.publish_dt_s - 1e-9) * cfg.publish_dt_s
        _maybe_publish(v, cfg, on_due)
        t_now = v.mission_time(now_ns)
        if v.parked:
            if v.mode == "tracking" and t_now >= 0.0:
                v.parked = False
                v.t_s = 0.0
            else:
                v.t_s = max(v.t_s, math.floor(t_now / dt) * dt)
                continue
        n = math.floor((t_now - v.t_s) / dt + 1e-9)
        if n <= 0:
            continue
        if n > 1:
            stats.missed_ticks += n - 1  # these ticks could not run within their own period
        if n > MAX_CATCH_UP_TICKS:
            stats.skipped_ticks += n - MAX_CATCH_UP_TICKS
            v.t_s += (n - MAX_CATCH_UP_TICKS) * dt
            n = MAX_CATCH_UP_TICKS
        m = v.mission
        key: tuple[str, str, int, int] | tuple[str, int] = (
            ("track", m.mission_id, round(v.t_s / dt), n) if v.mode == "tracking" and m is not None else ("free", n)
        )
        batch = batches.get(key)
        if batch is None:
            batches[key] = [v]
        else:
            batch.append(v)
    for key, vs in batches.items():
        for _ in range(key[-1]):
            # a tracking batch shares one tick time; before its mission time 0 it flies free
            if key[0] == "track" and vs[0].t_s >= 0.0:
                _tick_tracking(vs, vs[0].t_s, mono_s, cfg)
            else:
                _tick_free(vs, dt)
            stats.batches += 1
            stats.ticks += len(vs)
            for v in vs:
                v.t_s = round((v.t_s + dt) / dt) * dt  # stay exactly on the tick grid
                _maybe_publish(v, cfg, on_due)
    for v in woken:
        if v.parked:
            _maybe_publish(v, cfg, on_due)
        quiet = v.quiet_until_ns = _quiet_until_ns(v, cfg)
        if quiet < next_due_ns:
            next_due_ns = quiet
    return next_due_ns
