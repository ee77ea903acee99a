"""Fleet registry: which UAVs exist and how well we hear them (DESIGN §1, §4, §5 ``GET /uavs``; STYLE liveness).

UAVs are found two ways: by their liveliness token (``{prefix}/alive/uav/{id}``) and by their
state messages. Each has a link state:

* ``active`` — a state sample arrived within ``stale_after_s`` (1.0 s wall by default);
* ``stale`` — no sample for more than ``stale_after_s``;
* ``lost`` — no sample for more than ``lost_after_s`` (3.0 s), or its liveliness token was
  deleted. A deleted token is lost at once and stays lost until the token appears again
  (a sample still in flight after a kill must not revive it); a UAV that never had a token
  seen is judged on its samples alone.

When the ground station cannot hear states at all (its feed of them is down, or, deployed, its
own link to the router: :meth:`FleetRegistry.set_hearing`), links hold still, and the time spent
deaf does not count in any UAV's age. (The token DELETEs a lost router link brings never get here:
the bus does not report them, :mod:`server.bus.router_link`.)

Admission (issue 15): a UAV never seen before joins the registry (and so can be listed and
commanded) only through its liveliness token or an expectation (:meth:`FleetRegistry.expect`: a
mission names it); a state of an id the registry does not know is counted in
:attr:`FleetRegistry.unknown_states` and dropped (:meth:`FleetRegistry.admits`), unless
``admit_tokenless`` (scripted test fleets without tokens). States the plausibility gate quarantined
(:class:`server.ingest.states.StateGate`) never reach :meth:`FleetRegistry.observe_state`; they are
counted on the record by :meth:`FleetRegistry.observe_implausible` for the live alerts: a UAV is
``implausible`` from a quarantine until ``implausible_hold_s`` wall seconds pass without one (an
episode is measured on the receipt clock, whatever the mission's time scale).

Ages are measured on a monotonic clock (seconds), so a wall-clock step cannot lose a UAV;
``last_seen_ns`` is the wall time (UNIX ns) of the last receipt, for people and the API.
The registry is pure logic: observations carry their receipt times (or take them from the
injected :class:`~server.clock.Clock`), and :meth:`FleetRegistry.update` turns the passing
of time into :class:`LinkTransition` values for the manager to act on and to emit as events.
Not thread-safe: one owner feeds it (:class:`server.fleet.inbox.BusInbox` hands samples over).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final, Literal, TypeAlias

from protocol import UavMode, UavState
from server.clock import Clock, SystemClock

__all__ = ["LINK_STATES", "FleetRegistry", "LinkState", "LinkTransition", "UavRecord"]

LinkState: TypeAlias = Literal["active", "stale", "lost"]
LINK_STATES: Final[tuple[LinkState, ...]] = ("active", "stale", "lost")

NOT_HEARD: Final = "expected, not heard yet"
TOKEN_DELETED: Final = "liveliness token deleted"


@dataclass(slots=True)
class UavRecord:
    """What the ground station knows about one UAV. Times: wall UNIX ns and monotonic s."""

    uav_id: str
    link: LinkState
    """As of the last :meth:`FleetRegistry.update`."""
    reason: str
    """Why the link is not active (empty when active)."""
    first_seen_ns: int
    last_seen_ns: int
    """Wall time of the last state receipt (of the token or the expectation before any state)."""
    last_seen_mono_s: float
    """Monotonic time the age is counted from: the last receipt, moved forward by time spent deaf."""
    last_state: UavState | None = None
    token: bool | None = None
    """Liveliness token: True present, False deleted, None never seen."""
    samples: int = 0
    """State samples received."""
    changed_ns: int = 0
    """Wall time of the last link change."""
    quarantined: int = 0
    """States of this UAV quarantined as implausible (never its ``last_state``)."""
    quarantine_kind: str = ""
    """The kind of the last one (:data:`protocol.plausible.KINDS`)."""
    quarantined_mono_s: float = -math.inf
    """Monotonic time of the last quarantine."""
    implausible: bool = False
    """A state was quarantined within ``implausible_hold_s`` (as of the last update)."""

    @property
    def mission_id(self) -> str | None:
        """The mission its last state names (None before any state or when unassigned)."""
        return self.last_state.mission_id if self.last_state is not None else None

    @property
    def mode(self) -> UavMode | None:
        """The mode its last state reports (None before any state)."""
        return self.last_state.mode if self.last_state is not None else None


@dataclass(frozen=True)
class LinkTransition:
    """A change of a UAV's link state (``old`` is None when the UAV was first seen)."""

    uav_id: str
    old: LinkState | None
    new: LinkState
    reason: str
    mission_id: str | None
    """The mission the UAV's last state names."""


class FleetRegistry:
    """UAV records with active / stale / lost link states (module docstring).

    ``stale_after_s`` and ``lost_after_s``: wall seconds without a state sample
    (0 < stale < lost, finite). ``clock``: receipt times when an observation gives none.
    ``admit_tokenless``: a state alone makes a UAV known (module docstring, admission).
    ``implausible_hold_s``: how long a UAV stays ``implausible`` after a quarantine (wall s).
    """

    def __init__(
        self,
        *,
        clock: Clock | None = None,
        stale_after_s: float = 1.0,
        lost_after_s: float = 3.0,
        admit_tokenless: bool = True,
        implausible_hold_s: float = 5.0,
    ) -> None:
        if not (math.isfinite(stale_after_s) and math.isfinite(lost_after_s) and 0.0 < stale_after_s < lost_after_s):
            raise ValueError(f"need 0 < stale_after_s < lost_after_s (finite), got {stale_after_s} and {lost_after_s}")
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.stale_after_s = stale_after_s
        self.lost_after_s = lost_after_s
        self._records: dict[str, UavRecord] = {}
        self._reported: set[str] = set()
        self._hearing = True
        self._deaf_since_mono_s = 0.0
        self.admit_tokenless = admit_tokenless
        self.implausible_hold_s = implausible_hold_s
        self.unknown_states = 0
        """States dropped because their UAV is not known (no token, not expected)."""

    # -- observations -----------------------------------------------------------------------
    def observe_state(self, state: UavState, *, mono_s: float | None = None, wall_ns: int | None = None) -> UavRecord:
        """A state sample of ``state.uav_id`` received at ``mono_s`` / ``wall_ns`` (default: now)."""
        rec = self._record(state.uav_id, mono_s, wall_ns)
        rec.last_state = state
        rec.samples += 1
        self._seen(rec, mono_s, wall_ns)
        return rec

    def observe_admitted(self, items: Iterable[tuple[UavState, tuple[float, int]]]) -> None:
        """:meth:`observe_state` of each ``(state, (mono_s, wall_ns))`` that :meth:`admits` (the others
        counted in :attr:`unknown_states`), in one loop: a drain of the inbox applies thousands a second,
        and four method calls per state were most of its cost."""
        records, tokenless = self._records, self.admit_tokenless
        for state, (mono_s, wall_ns) in items:
            rec = records.get(state.uav_id)
            if rec is None:
                if not tokenless:
                    self.unknown_states += 1
                    continue
                rec = self._record(state.uav_id, mono_s, wall_ns)
            rec.last_state = state
            rec.samples += 1
            if mono_s >= rec.last_seen_mono_s:  # as _seen: never back
                rec.last_seen_mono_s = mono_s
                rec.last_seen_ns = wall_ns

    def admits(self, uav_id: str) -> bool:
        """Whether a state of ``uav_id`` may be observed (module docstring, admission); counts a refusal."""
        if self.admit_tokenless or uav_id in self._records:
            return True
        self.unknown_states += 1
        return False

    def observe_implausible(self, uav_id: str, count: int, kind: str, *, mono_s: float | None = None) -> None:
        """``count`` states of ``uav_id`` were quarantined, the last one for ``kind`` at ``mono_s``
        (default: now); a UAV the registry does not know is ignored."""
        rec = self._records.get(uav_id)
        if rec is not None:
            rec.quarantined += count
            rec.quarantine_kind = kind
            rec.quarantined_mono_s = self.clock.monotonic_s() if mono_s is None else mono_s
            rec.implausible = True

    def observe_liveliness(
        self, uav_id: str, alive: bool, *, mono_s: float | None = None, wall_ns: int | None = None
    ) -> UavRecord:
        """The liveliness token of ``uav_id`` appeared (``alive``) or was deleted.

        An appearing token counts as a sign of life (the age restarts); a deleted one makes
        the UAV lost at the next :meth:`update` until the token appears again.
        """
        rec = self._record(uav_id, mono_s, wall_ns)
        rec.token = alive
        if alive:
            self._seen(rec, mono_s, wall_ns)
        return rec

    def expect(self, uav_id: str, *, mono_s: float | None = None, wall_ns: int | None = None) -> UavRecord:
        """Track a UAV that should exist but was not heard (e.g. after a restart).

        A new record starts ``stale`` with the age counted from now, so it becomes ``lost``
        after ``lost_after_s`` unless a sample arrives. A known UAV is left as it is.
        """
        known = self._records.get(uav_id)
        if known is not None:
            return known
        rec = self._record(uav_id, mono_s, wall_ns)
        rec.link, rec.reason = "stale", NOT_HEARD
        return rec

    def set_hearing(self, hearing: bool, now_mono_s: float | None = None) -> None:
        """Whether state samples can reach the registry now (the ground station's feed of them is up).

        While not hearing, no link changes for want of samples (a deleted token still makes a UAV
        lost): the silence of a feed that is down says nothing about the fleet. ``now_mono_s``
        (default the clock) is when the feed went down or came back: a feed noticed dead late may
        be declared deaf since its last sign of life. When hearing resumes, the time spent deaf is
        taken out of every UAV's age: ``last_seen_mono_s`` moves forward by it, so a UAV silent for
        0.5 s before a 10 s outage is 0.5 s silent after it."""
        now = self.clock.monotonic_s() if now_mono_s is None else now_mono_s
        if hearing and not self._hearing:
            start = self._deaf_since_mono_s
            for rec in self._records.values():
                if rec.last_seen_mono_s < now:
                    rec.last_seen_mono_s += now - max(start, rec.last_seen_mono_s)
        elif not hearing and self._hearing:
            self._deaf_since_mono_s = now
        self._hearing = hearing

    @property
    def hearing(self) -> bool:
        """See :meth:`set_hearing`."""
        return self._hearing

    # -- time -------------------------------------------------------------------------------
    def update(self, now_mono_s: float | None = None) -> list[LinkTransition]:
        """Re-judge every link at ``now_mono_s`` (default: the clock); the changes, by UAV id.

        A UAV seen for the first time is reported with ``old=None``.
        """
        now = self.clock.monotonic_s() if now_mono_s is None else now_mono_s
        wall = self.clock.wall_ns()
        out: list[LinkTransition] = []
        for uav_id in sorted(self._records):
            rec = self._records[uav_id]
            link, reason = self._judge(rec, now)
            first = uav_id not in self._reported
            if first or link != rec.link:
                out.append(LinkTransition(uav_id, None if first else rec.link, link, reason, rec.mission_id))
                rec.changed_ns = wall
                self._reported.add(uav_id)
            rec.link, rec.reason = link, reason
            rec.implausible = now - rec.quarantined_mono_s <= self.implausible_hold_s
        return out

    def _judge(self, rec: UavRecord, now_mono_s: float) -> tuple[LinkState, str]:
        if rec.token is False:
            return "lost", TOKEN_DELETED
        if not self._hearing:
            return rec.link, rec.reason
        age = now_mono_s - rec.last_seen_mono_s
        heard = rec.last_state is not None
        if age > self.lost_after_s:
            return "lost", f"no state for {age:.1f} s" if heard else f"{NOT_HEARD} after {age:.1f} s"
        if age > self.stale_after_s:
            return "stale", f"no state for {age:.1f} s" if heard else NOT_HEARD
        if not heard and rec.token is None:
            return "stale", NOT_HEARD  # only expected: nothing has been heard at all
        return "active", ""

    # -- queries ----------------------------------------------------------------------------
    def get(self, uav_id: str) -> UavRecord | None:
        """The record of ``uav_id`` or None (the live object: read, do not modify)."""
        return self._records.get(uav_id)

    def records(self) -> list[UavRecord]:
        """Every record, by UAV id."""
        return [self._records[k] for k in sorted(self._records)]

    def ids(self, link: LinkState | None = None) -> list[str]:
        """UAV ids (with that link state, as of the last update), sorted."""
        return sorted(k for k, r in self._records.items() if link is None or r.link == link)

    def __contains__(self, uav_id: object) -> bool:
        return uav_id in self._records

    def __len__(self) -> int:
        return len(self._records)

    def _seen(self, rec: UavRecord, mono_s: float | None, wall_ns: int | None) -> None:
        """A sign of life at these receipt times; never moves last_seen back (batches may be applied out of order)."""
        m = self.clock.monotonic_s() if mono_s is None else mono_s
        if m >= rec.last_seen_mono_s:
            rec.last_seen_mono_s = m
            rec.last_seen_ns = self.clock.wall_ns() if wall_ns is None else wall_ns

    def _record(self, uav_id: str, mono_s: float | None, wall_ns: int | None) -> UavRecord:
        rec = self._records.get(uav_id)
        if rec is None:
            m = self.clock.monotonic_s() if mono_s is None else mono_s
            w = self.clock.wall_ns() if wall_ns is None else wall_ns
            rec = UavRecord(uav_id, "active", "", first_seen_ns=w, last_seen_ns=w, last_seen_mono_s=m, changed_ns=w)
            self._records[uav_id] = rec
        return rec
