"""The onboard controller: the closed-loop laws evaluated from *local information only*.

A UAV knows its own state, the target track and the last samples of its neighbours in the
information architecture (chain: the UAV ahead; ring: both adjacent UAVs). :class:`LocalSpacing`
turns those views into the spacing-law speed (CONTROL_SPEC §9.1/§9.2) and is passed to
:func:`sim_core.closed_loop.closed_loop_rates`, so guidance, heading, spacing and adaptation
are exactly the laws of the offline simulator. :func:`onboard_tick` is one controller period
with the commands held (zero-order hold) while the plant moves — what an agent runs at 20 Hz.

Everything is vectorised over the K vehicles of one mission hosted in one process (arrays
``(K,)``); each vehicle still uses only its own neighbour views. Inertial ENU metres, rad, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from sim_core.angles import TWO_PI, wrap
from sim_core.closed_loop import LoopMode, LoopOutputs, LoopParams, advance_mode, closed_loop_rates
from sim_core.kinematics import track_position, unicycle_hold_step
from sim_core.spacing import chain_speed_local, ring_speed_local

__all__ = ["LocalSpacing", "Track", "initial_gaps", "onboard_tick"]

F64 = NDArray[np.float64]
BoolArr = NDArray[np.bool_]


@dataclass
class Track:
    """Last known sample of moving points (neighbour UAVs), arrays (K,): position m, velocity m/s, time s.

    Positions are predicted at constant velocity: ``p(t) = p + v (t - t_s)``.
    """

    x_m: F64
    y_m: F64
    vx_mps: F64
    vy_mps: F64
    t_s: F64

    @classmethod
    def empty(cls, k: int) -> Track:
        z = np.zeros(k)
        return cls(z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    def position_at(self, t_s: float) -> tuple[F64, F64]:
        x, y = track_position(
            t_s, position_m=(self.x_m, self.y_m), velocity_mps=(self.vx_mps, self.vy_mps), t0_s=self.t_s
        )
        return np.asarray(x), np.asarray(y)


def initial_gaps(raw_gap_rad: F64) -> F64:
    """Continuous representative of a gap at assignment when none is given: [0, 2 pi) (§9.2, CCW order)."""
    g = np.asarray(raw_gap_rad, dtype=np.float64)
    return g - TWO_PI * np.floor(g / TWO_PI)


class LocalSpacing:
    """Spacing-law speeds of K vehicles from their own neighbour views (CONTROL_SPEC §9.1/§9.2).

    ``active[k]`` False (leader, neighbour missing or stale) means the spacing term is dropped
    and the vehicle flies the nominal speed. For the ring, the two gaps of each vehicle are kept
    continuous in time from references ``gap_prev_rad``/``gap_next_rad`` (updated each tick by
    :meth:`commit`), so no gap is ever re-wrapped.
    """

    def __init__(
        self,
        p: LoopParams,
        architecture: Literal["chain", "ring"],
        *,
        active: BoolArr,
        ahead: Track | None = None,
        prev: Track | None = None,
        nxt: Track | None = None,
        gap_prev_rad: F64 | None = None,
        gap_next_rad: F64 | None = None,
    ) -> None:
        self.p = p
        self.architecture = architecture
        self.active = np.asarray(active, dtype=bool)
        self.ahead, self.prev, self.nxt = ahead, prev, nxt
        k = self.active.shape
        self.gap_prev_rad = np.zeros(k) if gap_prev_rad is None else np.asarray(gap_prev_rad, dtype=np.float64)
        self.gap_next_rad = np.zeros(k) if gap_next_rad is None else np.asarray(gap_next_rad, dtype=np.float64)
        if architecture == "chain" and ahead is None:
            raise ValueError("chain spacing needs the track of the UAV ahead")
        if architecture == "ring" and (prev is None or nxt is None):
            raise ValueError("ring spacing needs the tracks of both neighbours")

    def _polar(self, track: Track, t: float) -> tuple[F64, F64]:
        p = self.p
        x, y = track.position_at(t)
        tx, ty = track_position(t, position_m=p.target_position_m, velocity_mps=p.target_velocity_mps)
        rx, ry = x - tx, y - ty
        return np.arctan2(ry, rx), np.maximum(rx * rx + ry * ry, 1.0)

    def gaps(self, t: float, theta: F64) -> tuple[F64, F64, F64, F64]:
        """Continuous ring gaps (prev, next) at t and the neighbours' r^2 (prev, next)."""
        assert self.prev is not None and self.nxt is not None
        th_p, r2_p = self._polar(self.prev, t)
        th_n, r2_n = self._polar(self.nxt, t)
        gp = self.gap_prev_rad + wrap((theta - th_p) - self.gap_prev_rad)
        gn = self.gap_next_rad + wrap((th_n - theta) - self.gap_next_rad)
        return gp, gn, r2_p, r2_n

    def __call__(self, t: float, theta: F64, r2: F64) -> F64:
        p = self.p
        if self.architecture == "chain":
            assert self.ahead is not None
            th_a, r2_a = self._polar(self.ahead, t)
            v = chain_speed_local(
                theta,
                r2,
                th_a,
                r2_a,
                radius_m=p.radius_m,
                nominal_mps=p.nominal_mps,
                delta_max_mps=p.delta_max_mps,
                spacing_rad=p.spacing_rad,
            )
        else:
            gp, gn, r2_p, r2_n = self.gaps(t, theta)
            v = ring_speed_local(
                gp, gn, r2_p, r2, r2_n, radius_m=p.radius_m, nominal_mps=p.nominal_mps, delta_max_mps=p.delta_max_mps
            )
        out: F64 = np.where(self.active, v, p.nominal_mps)
        return out

    def commit(self, t: float, theta: F64) -> None:
        """Advance the continuous gap references to time t (ring; once per tick, active vehicles)."""
        if self.architecture != "ring":
            return
        gp, gn, _, _ = self.gaps(t, theta)
        self.gap_prev_rad = np.where(self.active, gp, self.gap_prev_rad)
        self.gap_next_rad = np.where(self.active, gn, self.gap_next_rad)

    def spacing_error_rad(self, t: float, theta: F64, r2: F64) -> F64:
        """Each vehicle's own spacing error signal (chain e_i, ring gap error to the next); NaN if inactive."""
        if self.architecture == "chain":
            assert self.ahead is not None
            th_a, _ = self._polar(self.ahead, t)
            e = wrap(th_a - theta - self.p.spacing_rad)
        else:
            _, gn, _, _ = self.gaps(t, theta)
            e = wrap(gn - self.p.spacing_rad)
        out: F64 = np.where(self.active, e, math.nan)
        return out


def onboard_tick(
    t_s: float, y: F64, mode: LoopMode, p: LoopParams, spacing: LocalSpacing, dt_s: float
) -> tuple[F64, LoopMode, LoopOutputs]:
    """One controller period: commands from local information at t_s, held for dt_s while the
    (simulated) plant moves exactly (§2) and the estimator integrates (explicit Euler, §7).

    ``y``: (3 or 7, K) state rows as in :mod:`sim_core.closed_loop`. Returns the state at
    t_s + dt_s, the mode after the step-boundary decisions, and the commands that were applied.
    """
    dy, out = closed_loop_rates(t_s, y, mode, p, speeds=spacing)
    y, mode, changed = advance_mode(y, mode, out, p)
    if changed:
        dy, out = closed_loop_rates(t_s, y, mode, p, speeds=spacing)
    spacing.commit(t_s, out.bearing_rad)
    nxt = y.copy()
    nxt[0], nxt[1], nxt[2] = unicycle_hold_step(
        y[0], y[1], y[2], out.airspeed_mps, out.turn_rate_radps, dt_s, wind_mps=p.wind_mps
    )
    if y.shape[0] > 3:
        nxt[3:] = y[3:] + dt_s * dy[3:]
    nxt[2] = wrap(nxt[2])
    return nxt, mode, out
