"""Is a UAV state physically possible after the previous one? The one judge of the station and the agents (issue 15).

A state is judged against the last *accepted* state of the same UAV (its baseline), with the
mission's limits (:class:`PlausibilityLimits`, from :func:`limits_for`; :data:`FLEET_LIMITS` when
the mission is unknown). It is rejected, with one of :data:`KINDS`, when:

* ``seq_back`` — its ``seq`` is more than ``seq_window`` below the baseline's;
* ``time_jump`` — its sender stamp ran ahead of the receipt clock by more than ``stamp_jump_s``
  (wall s), or went back by more than that on a newer ``seq``; or, on the same mission clock
  (same mission and mode), its ``t_s`` went back by more than ``time_jump_s`` on a newer ``seq``,
  or forward by more than ``time_scale x`` the stamps' advance plus ``time_jump_s``
  (DESIGN §7: ``t_s`` runs at ``time_scale`` mission seconds per wall second; an agent that catches
  up publishes several states with one stamp, but never ahead of its clock). A tracker forgives the
  forward leap when the state is not ahead of the most on-time state it accepted on that clock
  (:func:`lead_s` plus ``time_jump_s``): a receiver whose queue dropped part of a catch-up burst sees
  such leaps under one stamp;
* ``speed`` — it moved further than ``margin x speed_max_mps x |dt| + slack_m`` (ENU metres;
  ``dt`` in mission seconds on the same clock, else the larger of the receipt and stamp intervals
  x ``time_scale``: an assign or a start may move the clock, never the aircraft);
* ``turn`` — on the same clock, its heading turned by more than ``margin x turn_rate_max_radps x
  |dt| + turn_slack_rad`` (judged only while that bound is below pi: beyond, any heading is possible).

A ``seq`` at or below the baseline's within the window (a duplicate or a reordered sample) is
judged for motion with ``|dt|`` but never becomes the baseline.

Restarts (:class:`PlausibilityTracker`): an agent that restarts numbers its states from 0 again
(``uav_agent.host``, docs/wire.md). When nothing was accepted from a UAV for ``restart_silence_s``
(receipt time) and a state comes whose ``seq`` is below the baseline's, it is a restart: it becomes
the new baseline at once (counted in :attr:`PlausibilityTracker.restarts`). Any other rejected
state is a candidate for a new track: ``restart_run`` candidates in a row, each plausible after the
previous one, received ``restart_silence_s`` or more after the last accepted state, are adopted
(a moved clock or a baseline a liar poisoned costs at most that long). While the genuine source
keeps publishing, its accepted states keep the baseline fresh, so a lying source on the same key
can never take it over this way.

Pure scalar maths (no numpy, no I/O); times: ``t_s`` mission seconds, ``stamp_ns`` UNIX ns,
``received_s`` any monotonic clock of the receiver in seconds.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final, Literal, NamedTuple, Protocol, TypeAlias

from protocol.clock import TIME_SCALE_MAX
from protocol.messages import UavState

__all__ = [
    "FLEET_LIMITS",
    "JUDGE_COMPILED",
    "KINDS",
    "Fix",
    "ImplausibleKind",
    "PlausibilityLimits",
    "PlausibilityTracker",
    "fix_of",
    "judge",
    "lead_s",
    "limits_for",
]

ImplausibleKind: TypeAlias = Literal["speed", "turn", "seq_back", "time_jump"]
KINDS: Final[tuple[ImplausibleKind, ...]] = ("speed", "turn", "seq_back", "time_jump")
_Bounds: TypeAlias = tuple[int, float, float, float, float, float, float, float]
"""seq_window, stamp_jump_s, time scale, time_jump_s, margin x speed_max_mps, slack_m,
margin x turn_rate_max_radps, turn_slack_rad: what :func:`_judge` reads of the limits."""


@dataclass(frozen=True, slots=True)
class PlausibilityLimits:
    """What a UAV can do, with margins (module docstring). Speeds m/s per mission second, rates rad/s."""

    speed_max_mps: float
    """Largest ground speed: the largest airspeed plus the wind bound."""
    turn_rate_max_radps: float
    time_scale: float | None = None
    """Mission seconds per wall second of the UAV's clock (None: unknown, at most TIME_SCALE_MAX)."""
    margin: float = 1.5
    slack_m: float = 5.0
    turn_slack_rad: float = 0.05
    seq_window: int = 100
    time_jump_s: float = 2.0
    """Mission seconds ``t_s`` may run off its stamps."""
    stamp_jump_s: float = 5.0
    """Wall seconds the sender's stamps may run ahead of the receipt clock (bursts after a stall)."""
    restart_silence_s: float = 1.0
    restart_run: int = 10
    bounds: _Bounds = field(init=False, repr=False, compare=False)
    """Derived once from the fields above (:data:`_Bounds`)."""

    def __post_init__(self) -> None:
        for name in ("speed_max_mps", "turn_rate_max_radps", "margin", "time_jump_s", "stamp_jump_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("slack_m", "turn_slack_rad", "restart_silence_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.time_scale is not None and not (0 < self.time_scale <= TIME_SCALE_MAX):
            raise ValueError(f"time_scale must be in (0, {TIME_SCALE_MAX:g}], got {self.time_scale!r}")
        if self.seq_window < 0 or self.restart_run < 1:
            raise ValueError(f"need seq_window >= 0 and restart_run >= 1, got {self.seq_window}, {self.restart_run}")
        scale = self.time_scale if self.time_scale is not None else TIME_SCALE_MAX
        bounds = (self.seq_window, self.stamp_jump_s, scale, self.time_jump_s, self.margin * self.speed_max_mps,
                  self.slack_m, self.margin * self.turn_rate_max_radps, self.turn_slack_rad)  # fmt: skip
        object.__setattr__(self, "bounds", bounds)


def limits_for(
    *,
    airspeed_max_mps: float,
    turn_rate_max_radps: float,
    wind_mps: tuple[float, float] = (0.0, 0.0),
    time_scale: float | None = None,
) -> PlausibilityLimits:
    """The limits of a mission (MissionSpec / ControlParams fields; CONTROL_SPEC §2 S-2, S-3)."""
    return PlausibilityLimits(
        speed_max_mps=airspeed_max_mps + math.hypot(*wind_mps),
        turn_rate_max_radps=turn_rate_max_radps,
        time_scale=time_scale,
    )


FLEET_LIMITS: Final = PlausibilityLimits(speed_max_mps=150.0, turn_rate_max_radps=2.0)
"""For a state whose mission the judge does not know: beyond any fixed-wing of this class."""


class Fix(NamedTuple):
    """What the judge reads of one state (ENU m, rad, mission s, UNIX ns, receiver monotonic s)."""

    seq: int
    t_s: float
    stamp_ns: int
    x_m: float
    y_m: float
    heading_rad: float
    """NaN when unknown (no turn check)."""
    mission_id: str | None
    mode: str
    received_s: float


def fix_of(state: UavState, received_s: float) -> Fix:
    """What the judge reads of ``state``, received at ``received_s`` (the receiver's monotonic s)."""
    s = state
    return Fix(s.seq, s.t_s, s.stamp_ns, s.x_m, s.y_m, s.heading_rad, s.mission_id, s.mode, received_s)


_TAU: Final = 2.0 * math.pi


class Judged(Protocol):
    """What the judge reads of a state: a :class:`Fix`, or a :class:`~protocol.messages.UavState` itself
    (the gate's fast path: no copy per state), with its receipt time given apart."""

    @property
    def seq(self) -> int: ...
    @property
    def t_s(self) -> float: ...
    @property
    def stamp_ns(self) -> int: ...
    @property
    def x_m(self) -> float: ...
    @property
    def y_m(self) -> float: ...
    @property
    def heading_rad(self) -> float: ...
    @property
    def mission_id(self) -> str | None: ...
    @property
    def mode(self) -> str: ...


def judge(prev: Fix, new: Fix, limits: PlausibilityLimits) -> ImplausibleKind | None:
    """Why ``new`` cannot follow the accepted ``prev`` under ``limits``, or None (module docstring)."""
    return _judge(prev, prev.received_s, new, new.received_s, limits.bounds, -math.inf)


def lead_s(state: Judged, scale: float) -> float:
    """How far ``state``'s mission clock runs ahead of its stamps: ``t_s - scale x stamp`` (mission s, up
    to a constant of the mission's start). A sender is never ahead of its clock, only behind it when it
    catches up, so this never exceeds its value for a state sent on time."""
    return state.t_s - scale * (state.stamp_ns * 1e-9)


def _judge(p: Judged, p_recv: float, n: Judged, n_recv: float, b: _Bounds, lead_max: float) -> ImplausibleKind | None:
    """:func:`judge` on ``p`` received at ``p_recv`` and ``n`` at ``n_recv`` (s), with the limits' bounds;
    ``lead_max``: the largest :func:`lead_s` of this UAV's accepted states on this clock (-inf: unknown).

    ``t_s`` running ahead of the stamps since ``p`` is a time jump only if ``n`` is also ahead of the
    most on-time state seen: a sender that fell behind catches up with several states under one stamp,
    and a receiver that missed some of them (its queue full) sees ``t_s`` leap under the same stamp.

    Runs for every state the station and the agents receive (twice per state on the station's side):
    written for CPython's speed (locals, no calls), one expression per rule of the
    module docstring."""
    seq_window, stamp_jump_s, scale, time_jump_s, reach_mps, slack_m, turn_radps, turn_slack_rad = b
    seq, p_seq = n.seq, p.seq
    if seq < p_seq - seq_window:
        return "seq_back"
    newer = seq > p_seq
    d_recv = n_recv - p_recv
    d_stamp = (n.stamp_ns - p.stamp_ns) * 1e-9
    if d_stamp > (d_recv if d_recv > 0.0 else 0.0) + stamp_jump_s or (newer and d_stamp < -stamp_jump_s):
        return "time_jump"
    same_clock = n.mission_id == p.mission_id and n.mode == p.mode
    if same_clock:
        dt = n.t_s - p.t_s
        if (newer and dt < -time_jump_s) or (
            dt > scale * (d_stamp if d_stamp > 0.0 else 0.0) + time_jump_s
            and n.t_s - scale * (n.stamp_ns * 1e-9) > lead_max + time_jump_s
        ):
            return "time_jump"
        dt_abs = dt if dt >= 0.0 else -dt
    else:  # the stamps are bounded by the receipt clock above: a liar gains stamp_jump_s at most
        dt_abs = scale * max(abs(d_recv), abs(d_stamp))
    dx = n.x_m - p.x_m
    dy = n.y_m - p.y_m
    reach_m = reach_mps * dt_abs + slack_m  # >= 0
    if dx * dx + dy * dy > reach_m * reach_m:
        return "speed"
    if same_clock:
        allowed = turn_radps * dt_abs + turn_slack_rad
        # an unknown (NaN) or infinite heading makes the difference NaN, and no comparison holds
        if allowed < math.pi and abs((n.heading_rad - p.heading_rad + math.pi) % _TAU - math.pi) > allowed:
            return "turn"
    return None


@dataclass(slots=True)
class _Track:
    accepted: Judged
    accepted_s: float
    """When ``accepted`` was received (the receiver's monotonic s)."""
    candidate: Judged | None = None
    candidate_s: float = 0.0
    run: int = 0
    lead_max: float = -math.inf
    """The largest :func:`lead_s` of the accepted states on ``accepted``'s clock, at ``lead_scale``."""
    lead_scale: float = math.nan

    def lead(self, scale: float) -> float:
        """:attr:`lead_max` if it was taken at this time scale, else -inf (the judge then compares pairs)."""
        return self.lead_max if self.lead_scale == scale else -math.inf

    def follow(self, state: Judged, received_s: float, scale: float) -> None:
        """``state`` (accepted, newer) becomes the baseline; the lead follows it on the same clock."""
        prev = self.accepted
        lead = state.t_s - scale * (state.stamp_ns * 1e-9)
        if self.lead_scale == scale and state.mission_id == prev.mission_id and state.mode == prev.mode:
            if lead > self.lead_max:
                self.lead_max = lead
        else:
            self.lead_max, self.lead_scale = lead, scale
        self.accepted, self.accepted_s = state, received_s


@dataclass
class PlausibilityTracker:
    """The baseline of each UAV and the counts of what was rejected (module docstring). Not thread-safe."""

    quarantined: Counter[str] = field(default_factory=Counter)
    """Rejected states by kind."""
    restarts: int = 0
    """Restarts followed (a seq restart after silence, or a new track adopted)."""
    _tracks: dict[str, _Track] = field(default_factory=dict)

    def check(self, uav_id: str, fix: Fix, limits: PlausibilityLimits) -> ImplausibleKind | None:
        """Judge ``fix`` of ``uav_id``: None if accepted (the baseline follows it when newer), else the kind."""
        return self.check_state(uav_id, fix, fix.received_s, limits)

    def check_state(
        self, uav_id: str, state: Judged, received_s: float, limits: PlausibilityLimits
    ) -> ImplausibleKind | None:
        """:meth:`check` of ``state`` itself (a :class:`~protocol.messages.UavState`, kept as the baseline:
        states are immutable), received at ``received_s``."""
        b = limits.bounds
        scale = b[2]
        tr = self._tracks.get(uav_id)
        if tr is None:
            self._tracks[uav_id] = _Track(state, received_s, lead_max=lead_s(state, scale), lead_scale=scale)
            return None
        prev = tr.accepted
        kind = _judge(prev, tr.accepted_s, state, received_s, b, tr.lead(scale))
        if kind is None:
            if state.seq > prev.seq:
                tr.follow(state, received_s, scale)
            if tr.candidate is not None:
                tr.candidate, tr.run = None, 0
            return None
        silent = received_s - tr.accepted_s >= limits.restart_silence_s
        if silent and state.seq < prev.seq:
            self._adopt(tr, state, received_s, scale)
            return None
        cand = tr.candidate
        follows = (
            cand is not None
            and state.seq > cand.seq
            and _judge(cand, tr.candidate_s, state, received_s, b, -math.inf) is None
        )
        tr.run = tr.run + 1 if follows else 1
        tr.candidate, tr.candidate_s = state, received_s
        if silent and tr.run >= limits.restart_run:
            self._adopt(tr, state, received_s, scale)
            return None
        self.quarantined[kind] += 1
        return kind

    def check_many(
        self,
        states: Sequence[UavState],
        received_s: float,
        limits: Mapping[str | None, PlausibilityLimits],
        default: PlausibilityLimits,
    ) -> list[tuple[int, ImplausibleKind]]:
        """:meth:`check_state` of each of ``states`` received together at ``received_s``, with the limits
        of its mission (``default`` for a mission not in ``limits``): the index and kind of each rejected
        one, in order (empty when all are accepted). The usual case — a known UAV with no candidate
        track, a newer state on its baseline's clock, plausibly following it — is judged at once: compiled
        (``protocol/_judge.c``, the same expressions; :data:`JUDGE_COMPILED`) when ``states`` is a list or
        tuple and ``limits`` a dict, else inline below (docs/plausibility.md "Cost"); any other state goes
        the whole way (:meth:`check_state`), in arrival order."""
        tracks = self._tracks
        rejected: list[tuple[int, ImplausibleKind]] = []
        if _usual is not None and type(limits) is dict and type(states) in (list, tuple):
            # the usual case compiled (protocol/_judge.c): it takes states in order up to the first one
            # that is not, which goes the whole way here; then on from the next
            size, i = len(states), 0
            while (i := _usual(states, i, received_s, tracks, limits, default)) < size:
                n = states[i]
                kind = self.check_state(n.uav_id, n, received_s, limits.get(n.mission_id, default))
                if kind is not None:
                    rejected.append((i, kind))
                i += 1
            return rejected
        lim_get, tr_get, pi, tau = limits.get, tracks.get, math.pi, _TAU
        for i, n in enumerate(states):
            lim = lim_get(n.mission_id, default)
            tr = tr_get(n.uav_id)
            if tr is not None and tr.candidate is None:
                # the usual case, the judge's rules (:func:`_judge`) inlined for a newer state on the same
                # clock: each test below is one of its rules negated, so what passes here it accepts;
                # anything else (or a NaN) goes the whole way below, which decides
                p = tr.accepted
                if n.seq > p.seq and n.mission_id == p.mission_id and n.mode == p.mode:
                    _, stamp_jump_s, scale, time_jump_s, reach_mps, slack_m, turn_radps, turn_slack_rad = lim.bounds
                    d_recv = received_s - tr.accepted_s
                    d_stamp = (n.stamp_ns - p.stamp_ns) * 1e-9
                    dt = n.t_s - p.t_s
                    lead = n.t_s - scale * (n.stamp_ns * 1e-9)
                    same_scale = tr.lead_scale == scale
                    if (
                        -stamp_jump_s <= d_stamp <= (d_recv if d_recv > 0.0 else 0.0) + stamp_jump_s
                        and dt >= -time_jump_s
                        and (
                            dt <= scale * (d_stamp if d_stamp > 0.0 else 0.0) + time_jump_s
                            or lead <= (tr.lead_max if same_scale else -math.inf) + time_jump_s
                        )
                    ):
                        dt_abs = dt if dt >= 0.0 else -dt
                        dx = n.x_m - p.x_m
                        dy = n.y_m - p.y_m
                        reach_m = reach_mps * dt_abs + slack_m
                        allowed = turn_radps * dt_abs + turn_slack_rad
                        if dx * dx + dy * dy <= reach_m * reach_m and not (
                            allowed < pi and abs((n.heading_rad - p.heading_rad + pi) % tau - pi) > allowed
                        ):
                            if not same_scale:  # :meth:`_Track.follow` on the same clock
                                tr.lead_max, tr.lead_scale = lead, scale
                            elif lead > tr.lead_max:
                                tr.lead_max = lead
                            tr.accepted, tr.accepted_s = n, received_s
                            continue
            kind = self.check_state(n.uav_id, n, received_s, lim)
            if kind is not None:
                rejected.append((i, kind))
        return rejected

    def accept(self, uav_id: str, fix: Fix) -> None:
        """Take ``fix`` of ``uav_id`` as its baseline unjudged (a state the receiver knows to be genuine,
        e.g. an agent host's own vehicle's)."""
        self.accept_state(uav_id, fix, fix.received_s)

    def accept_state(self, uav_id: str, state: Judged, received_s: float) -> None:
        """:meth:`accept` of ``state`` itself, received (or sent) at ``received_s``."""
        tr = self._tracks.get(uav_id)
        if tr is None:
            self._tracks[uav_id] = _Track(state, received_s)
        else:  # its lead is taken again at the next judged state (no limits here)
            tr.accepted, tr.accepted_s, tr.candidate, tr.run = state, received_s, None, 0
            tr.lead_max, tr.lead_scale = -math.inf, math.nan

    def _adopt(self, tr: _Track, state: Judged, received_s: float, scale: float) -> None:
        tr.accepted, tr.accepted_s, tr.candidate, tr.run = state, received_s, None, 0
        tr.lead_max, tr.lead_scale = lead_s(state, scale), scale
        self.restarts += 1

    def forget(self, uav_id: str) -> None:
        """Drop the baseline of ``uav_id`` (its next state is accepted as a new one)."""
        self._tracks.pop(uav_id, None)

    def __len__(self) -> int:
        return len(self._tracks)


def _compiled_usual() -> _Usual | None:
    """The compiled usual case (``protocol/_judge.c``, built by setup.py), None where it was not built."""
    try:
        from protocol import _judge
    except ImportError:
        return None
    _judge.setup(UavState, _Track, PlausibilityLimits)
    return _judge.usual


class _Usual(Protocol):
    def __call__(
        self,
        states: Sequence[UavState],
        start: int,
        received_s: float,
        tracks: dict[str, _Track],
        limits: Mapping[str | None, PlausibilityLimits],
        default: PlausibilityLimits,
        /,
    ) -> int: ...


_usual: _Usual | None = _compiled_usual()
JUDGE_COMPILED: Final[bool] = _usual is not None
"""Whether :meth:`PlausibilityTracker.check_many` takes the usual case compiled (else in Python: 7-24x the
cost per state, docs/plausibility.md "Cost")."""
