"""One simulated UAV as its onboard computer sees it: plant, controller memory, mode machine.

The mode machine (issue "UAV agents over Zenoh"):

=========  ==================================================================  ==========
mode       behaviour                                                           left by
=========  ==================================================================  ==========
idle       loiter on a minimum-radius circle where it is (parked before a     assign
           first flight when placed from a spec, so a run reproduces
           ``skyring sim``)
assigned   knows its mission, slot, neighbours and clock; keeps loitering      start
tracking   flies the standoff-tracking laws from local information only       hold, return, release, abort
hold       loiters where it is, mission kept                                   resume
return     flies the guidance field onto a loiter circle around home           assign, release
released   mission cleared, loiters where it is                                assign
=========  ==================================================================  ==========

Commands are validated here and answered with (ok, reason); nothing in this module does I/O.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property

from protocol.control import ControlParams
from protocol.messages import Command, UavState
from protocol.mission import MissionSpec
from protocol.plausible import FLEET_LIMITS, PlausibilityLimits, limits_for
from sim_core.closed_loop import LoopParams, loop_params

__all__ = ["DEFAULT_HEADING_GAIN_PER_S", "HOME_LOITER_FACTOR", "Assignment", "Sample", "Vehicle", "neighbour_limits"]

HOME_LOITER_FACTOR = 4.0
"""Return-home circle radius = this x minimum turn radius (rd >= 4 rho_min: flyable from any start, §4)."""
DEFAULT_HEADING_GAIN_PER_S: float = MissionSpec.model_fields["heading_gain_per_s"].default
"""Heading-law gain of a vehicle that has not been assigned a mission yet: the MissionSpec default."""


@dataclass(slots=True)
class Sample:
    """Latest sample of a neighbour UAV or the target: ENU position m, ground velocity m/s at mission t_s."""

    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    t_s: float
    seq: int
    received_mono_s: float
    """Local monotonic receive time (s): staleness is judged on it, in wall seconds."""


@dataclass
class Assignment:
    """What a (per-UAV, v2) assign command gives a UAV (DESIGN §7 clock included).

    ``control`` is the contract as received; ``params`` the loop parameters built from it
    (theta_d from the command) by :func:`sim_core.closed_loop.loop_params`.
    """

    mission_id: str
    control: ControlParams
    slot: int
    neighbour_ids: tuple[str, ...]
    spacing_rad: float
    t0_ns: int
    time_scale: float
    target_id: str
    params: LoopParams
    gap_prev_rad: float | None = None
    gap_next_rad: float | None = None
    _plausibility: tuple[float, PlausibilityLimits] | None = field(default=None, repr=False, compare=False)

    @property
    def plausibility(self) -> PlausibilityLimits:
        """What a neighbour of this mission can do (issue 15: an implausible neighbour state is ignored),
        on the mission's clock as it is now: a start may change :attr:`time_scale`, and limits built for
        the assignment's scale would take every state of a faster clock for a time jump."""
        cached = self._plausibility
        if cached is not None and cached[0] == self.time_scale:
            return cached[1]
        c = self.control
        lim = limits_for(
            airspeed_max_mps=c.airspeed_max_mps,
            turn_rate_max_radps=c.turn_rate_max_radps,
            wind_mps=c.wind_mps,
            time_scale=self.time_scale,
        )
        self._plausibility = (self.time_scale, lim)
        return lim

    @cached_property  # control and neighbours never change (a re-plan is a new Assignment; start may move the clock)
    def ahead_id(self) -> str | None:
        """Chain: the UAV this one follows (None for the leader)."""
        return self.neighbour_ids[0] if self.control.architecture == "chain" and self.neighbour_ids else None

    @cached_property
    def ring_ids(self) -> tuple[str, str] | None:
        """Ring: (previous, next) neighbour ids; for n = 2 both are the other UAV."""
        if self.control.architecture != "ring" or not self.neighbour_ids:
            return None
        if len(self.neighbour_ids) == 1:
            return self.neighbour_ids[0], self.neighbour_ids[0]
        return self.neighbour_ids[0], self.neighbour_ids[1]


@dataclass(slots=True)
class Vehicle:
    """State of one simulated UAV. Plant: inertial ENU (m), heading (rad), airspeed/turn-rate commands."""

    uav_id: str
    x_m: float
    y_m: float
    heading_rad: float
    altitude_m: float = 120.0
    parked: bool = False
    cruise_mps: float = 20.0
    turn_rate_max_radps: float = 0.3
    heading_gain_per_s: float = DEFAULT_HEADING_GAIN_PER_S
    """Gain k of the §6 heading law (1/s) for free flight (return home): the last mission's, else the spec default."""
    wind_mps: tuple[float, float] = (0.0, 0.0)
    mode: str = "idle"
    mission: Assignment | None = None
    t0_ns: int = 0
    time_scale: float = 1.0
    t_s: float = 0.0
    """Mission time (s) the plant state refers to."""
    airspeed_mps: float = 0.0
    turn_rate_radps: float = 0.0
    home_m: tuple[float, float] = (0.0, 0.0)
    # onboard controller memory (CONTROL_SPEC §6, §7, §9.2)
    estimator: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    adapting: bool = False
    loiter_phase: int = 1
    loiter_sign: float = 0.0
    theta_ref_rad: float = math.nan
    gap_prev_rad: float = math.nan
    gap_next_rad: float = math.nan
    neighbours: dict[str, Sample] = field(default_factory=dict)
    target: Sample | None = None
    degraded: bool = False
    spacing_error_rad: float = math.nan
    estimate_mps: tuple[float, float] = (0.0, 0.0)
    range_m: float | None = None
    bearing_rad: float | None = None
    seq: int = 0
    next_publish_t_s: float = 0.0
    received: Counter[str] = field(default_factory=Counter)
    """Count of state samples received per key (the local-information check)."""
    spec_start: tuple[float, float, float] | None = None
    """Initial state (x, y, heading) from a spec: where a parked vehicle starts its first mission."""
    state_template: tuple[tuple[str, str | None, int | None, float], UavState] | None = field(
        default=None, repr=False, compare=False
    )
    """The host's state message of this vehicle for its (mode, mission id, slot, altitude), the key
    first: :meth:`uav_agent.host.AgentHost.state_of` replaces the fields that change every publish."""
    quiet_until_ns: int = 0
    """Wall time (UNIX ns) before which the engine has nothing to do for this vehicle (its next tick or
    publish, :func:`uav_agent.engine.advance`); 0, "look now", after any command or clock change."""

    def __post_init__(self) -> None:
        self.home_m = (self.x_m, self.y_m)
        if self.spec_start is None:
            self.spec_start = (self.x_m, self.y_m, self.heading_rad)
        self.airspeed_mps = self.airspeed_mps or self.cruise_mps

    # -- clock ------------------------------------------------------------------------------
    def mission_time(self, now_ns: int) -> float:
        """Mission time (s) of this vehicle's clock at wall time now_ns (DESIGN §7)."""
        return (now_ns - self.t0_ns) * 1e-9 * self.time_scale

    def set_clock(self, t0_ns: int, time_scale: float, now_ns: int, dt_s: float) -> None:
        """Switch to a mission clock; the plant time snaps to the tick grid (no state jump)."""
        self.t0_ns, self.time_scale = t0_ns, time_scale
        self.quiet_until_ns = 0
        t = self.mission_time(now_ns)
        self.t_s = math.floor(t / dt_s) * dt_s
        self.next_publish_t_s = self.t_s

    # -- commands ---------------------------------------------------------------------------
    def handle(self, cmd: Command, now_ns: int, *, dt_s: float) -> tuple[bool, str]:
        """Apply a command; returns (ok, reason). A refusal leaves the vehicle unchanged."""
        self.quiet_until_ns = 0  # whatever it changes, the engine looks at this vehicle again at once
        if cmd.op != "assign" and cmd.mission_id is not None:
            mine = self.mission.mission_id if self.mission else None
            if cmd.mission_id != mine:
                return False, f"command is for mission {cmd.mission_id!r} but this UAV flies {mine!r}"
        handler = getattr(self, f"_cmd_{cmd.op}")
        result: tuple[bool, str] = handler(cmd, now_ns, dt_s)
        return result

    def _cmd_assign(self, cmd: Command, now_ns: int, dt_s: float) -> tuple[bool, str]:
        control = cmd.control
        assert control is not None and cmd.mission_id is not None and cmd.slot is not None
        assert cmd.neighbour_ids is not None and cmd.spacing_rad is not None and cmd.target_id is not None
        assert cmd.t0_ns is not None and cmd.time_scale is not None
        if (
            self.mission is not None
            and self.mission.mission_id != cmd.mission_id
            and self.mode in ("assigned", "tracking", "hold")
        ):
            return False, f"busy: {self.mode} mission {self.mission.mission_id!r}; release it first"
        if self.uav_id in cmd.neighbour_ids:
            return False, "a UAV cannot be its own neighbour"
        n = control.n_uavs
        want = {"chain": (0, 1), "ring": (0,) if n == 1 else (1,) if n == 2 else (2,)}[control.architecture]
        if len(cmd.neighbour_ids) not in want:
            return False, (
                f"{control.architecture} with {n} UAVs needs {' or '.join(map(str, want))} neighbour ids, "
                f"got {len(cmd.neighbour_ids)}"
            )
        same = self.mission is not None and self.mission.mission_id == cmd.mission_id
        clock_changed = self.mission is None or (self.mission.t0_ns, self.mission.time_scale) != (
            cmd.t0_ns,
            cmd.time_scale,
        )
        self.mission = Assignment(
            mission_id=cmd.mission_id,
            control=control,
            slot=cmd.slot,
            neighbour_ids=tuple(cmd.neighbour_ids),
            spacing_rad=cmd.spacing_rad,
            t0_ns=cmd.t0_ns,
            time_scale=cmd.time_scale,
            target_id=cmd.target_id,
            params=loop_params(control, spacing_rad=cmd.spacing_rad),
            gap_prev_rad=cmd.gap_prev_rad,
            gap_next_rad=cmd.gap_next_rad,
        )
        self.wind_mps = control.wind_mps
        self.cruise_mps = control.nominal_mps
        self.turn_rate_max_radps = control.turn_rate_max_radps
        self.heading_gain_per_s = control.heading_gain_per_s
        self.neighbours = {k: v for k, v in self.neighbours.items() if k in cmd.neighbour_ids}
        self.gap_prev_rad = self.gap_next_rad = math.nan  # re-initialised from the next samples
        if clock_changed:
            self.set_clock(cmd.t0_ns, cmd.time_scale, now_ns, dt_s)
        if not (same and self.mode in ("tracking", "hold")):
            self.mode = "assigned"
        return True, ""

    def _cmd_start(self, cmd: Command, now_ns: int, dt_s: float) -> tuple[bool, str]:
        if self.mission is None or self.mode not in ("assigned", "tracking"):
            return False, f"cannot start from mode {self.mode!r}: no mission assigned"
        if cmd.t0_ns is not None or cmd.time_scale is not None:
            self.mission.t0_ns = cmd.t0_ns if cmd.t0_ns is not None else self.mission.t0_ns
            self.mission.time_scale = cmd.time_scale if cmd.time_scale is not None else self.mission.time_scale
            self.set_clock(self.mission.t0_ns, self.mission.time_scale, now_ns, dt_s)
        if self.mode == "assigned":
            self.mode = "tracking"
            self._reset_controller()
        return True, ""

    def _cmd_hold(self, cmd: Command, now_ns: int, dt_s: float) -> tuple[bool, str]:
        if self.mode != "tracking":
            return False, f"hold needs mode 'tracking', not {self.mode!r}"
        self.mode = "hold"
        return True, ""

    def _cmd_resume(self, cmd: Command, now_ns: int, dt_s: float) -> tuple[bool, str]:
        if self.mode != "hold":
            return False, f"resume needs mode 'hold', not {self.mode!r}"
        self.mode = "tracking"
        self._reset_controller()
        return True, ""

    def _cmd_return(self, cmd: Command, now_ns: int, dt_s: float) -> tuple[bool, str]:
        if self.parked:
            return False, "parked at its start point: nothing to return from"
        self.mode = "return"
        return True, ""

    def _cmd_release(self, cmd: Command, now_ns: int, dt_s: float) -> tuple[bool, str]:
        self.mission = None
        self.mode = "released"
        self.neighbours.clear()
        return True, ""

    def _cmd_abort(self, cmd: Command, now_ns: int, dt_s: float) -> tuple[bool, str]:
        if self.mission is None:
            return False, "no mission to abort"
        self.mission = None
        self.neighbours.clear()
        self.mode = "idle" if self.parked else "return"
        return True, ""

    def _reset_controller(self) -> None:
        """Fresh controller memory when tracking (re)starts: capture gate and loiter phase reset (§6, §7)."""
        self.estimator = [0.0, 0.0, 0.0, 0.0]
        self.adapting = False
        self.loiter_phase = 1
        self.loiter_sign = 0.0
        self.theta_ref_rad = math.nan
        self.gap_prev_rad = self.gap_next_rad = math.nan

    @property
    def home_radius_m(self) -> float:
        """Radius of the return-home loiter circle (m)."""
        return HOME_LOITER_FACTOR * self.cruise_mps / self.turn_rate_max_radps


def neighbour_limits(readers: list[Vehicle]) -> PlausibilityLimits:
    """The limits a neighbour state read by ``readers`` is judged with: the first one's mission's
    (neighbours fly the same mission), else the fleet's (:mod:`protocol.plausible`)."""
    for v in readers:
        if v.mission is not None:
            return v.mission.plausibility
    return FLEET_LIMITS
