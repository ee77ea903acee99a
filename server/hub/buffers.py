"""Per-client buffers of the WebSocket hub (DESIGN §5): coalescing per subscription, a bounded outgoing queue.

Pure data structures, no I/O and no clock of their own (times are monotonic seconds passed in),
so the rate and drop rules are tested with a fake clock.

:class:`Subscription` — one client's interest in one mission. Producers *offer* data; the
hub's ticker *flushes* it when due, each flush giving at most one ``state`` frame with the newest
sample per UAV offered since the previous flush (by arrival), every event offered since (in
order, never coalesced; at most ``max_events`` held, the oldest dropped beyond that) and the
latest metrics if they changed. Not thread-safe: the hub calls it under its lock.

*Rate.* A flush is allowed one period (``P = 1 / max_rate_hz``) after the previous one's
schedule — a *virtual schedule* that moves one period per flush, never back (a generic cell
rate algorithm: ``next_due_s = max(next_due_s, sent) + P``, see :meth:`Subscription.flush`) —
or up to :data:`CATCH_UP_PERIODS` of a period earlier for the frame of the round right after
the previous frame's, while the rounds come no faster than the rate (:data:`PACE_ROUNDS`).
So n flushes span at least ``(n - 1) P`` minus :data:`CATCH_UP_PERIODS` of a period (and
:data:`FLUSH_SLACK_S`): at most ``max_rate_hz`` a second on average, in any one second at most
one more (at a whole-number rate; a strict one-period spacing with its slack allowed as many),
and never two closer than a quarter period. Why the early frame: the mission's rounds come at
10 Hz, as fast as a 10 Hz subscription may go, so with one period between frames a round that
completed late (its last sample of 1000 late: frames 28 ms p50 / 59 ms p95 behind the earliest)
pushed the schedule back by its lateness; the next round, on time, then found its frame not yet
allowed, was old by then (below) and skipped — 46 of 595 rounds in a minute with 1000 UAVs on 2
hosts, 9.1 frames/s (``bench/ws_rounds.py``, 2026-12-17, docs/capacity.md). Catching up on the
schedule sends that round too, while the average rate stays the subscription's. The schedule
still keeps the largest lateness seen, less the catch-up: frames may then stay up to
:data:`MAX_AGE_PERIODS` behind their rounds, beyond that one round is skipped and the schedule
starts again from the next (a subscription at the rounds' own rate cannot make lateness up otherwise).

*Rounds.* A mission's UAVs publish on one grid of mission time (every 0.1 s of ``t_s``, DESIGN
§4), so the samples of one instant — a *round* — arrive together, spread over a few tens of
ms. A state frame waits for its round rather than leaving on a free-running timer, so that a
frame holds one instant and its samples do not wait up to a period (docs/capacity.md): once the
flush is allowed, the frame goes out as soon as every UAV *expected* (one that offered a sample
within the last :data:`EXPECT_WINDOW_S`) has offered the newest round —
:meth:`Subscription.offer_states` says when a round completes, so the hub can wake its ticker.
Bounds, so that a silent UAV or an irregular source never holds frames back for long:

- an incomplete round is flushed as it is :data:`HOLD_PERIODS` of a period after the schedule's
  time (``next_due_s``);
- a round that completed more than :data:`MAX_AGE_PERIODS` of a period before the flush became
  allowed is old — flushing it then would keep every later frame that late (the schedule
  would ratchet to the slowest round seen) — so the frame waits for the next round instead,
  at most one more period;
- samples without a finite ``t_s`` take no part in rounds; with nothing to wait for (no
  expected UAV, no state channel) a flush is due as soon as the schedule allows;
- a newest round that goes silent for :data:`EXPECT_WINDOW_S` (one UAV's ``t_s`` far ahead of
  the others', or the mission clock set back) is forgotten: rounds start again from the next
  sample;
- a source whose samples are not on a common grid (each UAV its own ``t_s``, as from vehicles
  with their own clocks) has no rounds to wait for: when less than half of a frame's samples
  were of its newest round, the next flushes go on the schedule alone (judged again at each one).

:class:`OutQueue` — what is waiting to go out on one socket, in three lanes: control (acks,
errors, pongs; sent first), events (``event`` and ``station_event`` frames) and data (``state``
and ``metrics`` frames, ``size`` of them). Events and data leave in the order they were queued,
but each lane has its own bound: a slow client's state frames push out its oldest state frames,
never an event (DESIGN §5: every event is delivered; foxglove's lesson, STYLE). A full lane
drops its oldest message; drops are counted by kind and mission and reported by
:meth:`OutQueue.pop` as one ``dropped`` notice ahead of the next message
(:func:`server.hub.messages.dropped_notice`), so a client that lost events knows to fetch them
(``GET /missions/{id}/events?after_id=``). Used from the event loop only.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, TypeAlias

import msgspec

from server.hub import messages as wm

__all__ = [
    "CATCH_UP_PERIODS",
    "CONTROL_LANE_SIZE",
    "EXPECT_WINDOW_S",
    "FLUSH_SLACK_S",
    "HOLD_PERIODS",
    "MAX_AGE_PERIODS",
    "PACE_ROUNDS",
    "OutQueue",
    "RoundOffer",
    "Subscription",
    "round_key",
]

Sample: TypeAlias = Mapping[str, Any] | msgspec.Struct
"""A UAV state: a JSON-ready dict or a wire struct (:class:`protocol.UavState`)."""

CATCH_UP_PERIODS = 0.75
"""How much earlier than its schedule (in periods) the frame of the round right after the previous frame's may leave."""
PACE_ROUNDS = 10
"""Frames catch up only while the last this many gaps between round starts add up to this many periods less one."""
CONTROL_LANE_SIZE = 32
"""Acks, errors and pongs held for one client; a client that floods us is closed long before."""
EXPECT_WINDOW_S = 0.5
"""A UAV that offered a sample within this many seconds is expected in every round (states are 10 Hz)."""
HOLD_PERIODS = 0.5
"""How long (in periods) an incomplete round may hold a frame back once the frame is allowed."""
MAX_AGE_PERIODS = 0.25
"""A round completed more than this (in periods) before the frame was allowed is old: wait for the next."""
FLUSH_SLACK_S = 0.002
"""A flush that leaves at most this long after it became due keeps the schedule (see :meth:`Subscription.flush`)."""
_ROUND_KEYS_PER_S = 1000.0  # t_s values are grouped into rounds by the millisecond
_Item: TypeAlias = tuple[int, str, str | None, str]  # (arrival seq, op, mission_id, text)


class RoundOffer:
    """A batch of samples all of round ``key`` offered at monotonic ``now_s``, as
    :meth:`Subscription.offer_round` takes it: ``states`` maps each UAV to its newest sample of the
    batch (a later sample of a UAV replaces an earlier one, as offered one by one) and ``seen_s`` each
    UAV to ``now_s``. Built once and offered to every subscription; not to be changed after."""

    __slots__ = ("key", "now_s", "seen_s", "states")

    def __init__(self, uav_ids: Sequence[str], samples: Sequence[Sample], key: int, *, now_s: float) -> None:
        """``uav_ids[i]`` is the UAV of ``samples[i]``."""
        self.states: dict[str, Sample] = dict(zip(uav_ids, samples, strict=True))
        self.seen_s: dict[str, float] = dict.fromkeys(self.states, now_s)
        self.key = key
        self.now_s = now_s


class Subscription:
    """One client's subscription to one mission (module docstring): pending data and its next due time."""

    def __init__(
        self, mission_id: str, channels: Iterable[str], *, max_rate_hz: float, max_events: int, now_s: float
    ) -> None:
        """``max_rate_hz`` frames per second (> 0), ``max_events`` held between flushes, ``now_s`` monotonic."""
        if not max_rate_hz > 0.0:
            raise ValueError(f"max_rate_hz must be > 0, got {max_rate_hz}")
        if max_events < 1:
            raise ValueError(f"max_events must be >= 1, got {max_events}")
        self.mission_id = mission_id
        self.channels: frozenset[str] = frozenset()
        self.period_s = 1.0 / max_rate_hz
        self.max_rate_hz = max_rate_hz
        self.next_due_s = now_s
        self.unreported_drops = 0
        self._states: dict[str, Sample] = {}
        self._events: deque[Mapping[str, Any]] = deque()
        self._max_events = max_events
        self._metrics: Mapping[str, Any] | None = None
        self._seen_s: dict[str, float] = {}  # uav_id -> monotonic time of its latest offered sample
        self._expected = 0  # UAVs expected in a round (counted at each flush)
        self._round_key: int | None = None  # the newest round offered: t_s in ms
        self._round_ids: set[str] = set()  # UAVs that offered it
        self._round_seen_s = 0.0  # when its latest sample came
        self._round_done_s: float | None = None  # when it completed (None: not complete)
        self._previous_done_s: float | None = None  # when the round before it completed
        self._flushed_key: int | None = None  # the newest round at the last flush: late samples of it wait
        self._rounds_on = True  # whether the mission's samples come in rounds (judged at each flush)
        self._round_every_s: float | None = None  # t_s between the last two rounds (wall s at time scale 1)
        self._new_rounds = 0  # rounds begun since the last flush (1: the newest follows the flushed one)
        self._starts: deque[float] = deque(maxlen=PACE_ROUNDS + 1)  # when the latest rounds began (monotonic s)
        self.update(channels, max_rate_hz=max_rate_hz)

    def update(self, channels: Iterable[str], *, max_rate_hz: float) -> None:
        """Change channels and rate (a repeated subscribe); data of channels no longer wanted is discarded."""
        self.channels = frozenset(channels)
        self.max_rate_hz = max_rate_hz
        self.period_s = 1.0 / max_rate_hz
        if "state" not in self.channels:
            self._states.clear()
            self._seen_s.clear()
            self._expected = 0
        if "events" not in self.channels:
            self._events.clear()
        if "metrics" not in self.channels:
            self._metrics = None

    def offer_states(self, samples: Iterable[tuple[str, Sample]], *, now_s: float) -> bool:
        """``(uav_id, sample)`` pairs offered at monotonic ``now_s``; a later sample of a UAV replaces the
        pending one. True when this offer completed the newest round (module docstring)."""
        return self.offer_keyed([(uav_id, sample, round_key(sample)) for uav_id, sample in samples], now_s=now_s)

    def offer_round(self, offer: RoundOffer) -> bool:
        """:meth:`offer_keyed` of samples that are all of one round (:class:`RoundOffer`): the same
        outcome, the bookkeeping done once for the batch instead of once per sample, with the batch's
        mappings built once for every subscription (a burst of one round is the usual offer; the hub
        makes it to every subscription of the mission)."""
        if "state" not in self.channels:
            return False
        self._states.update(offer.states)
        self._seen_s.update(offer.seen_s)
        now_s = offer.now_s
        if not offer.states or not self._enter_round(offer.key, now_s):
            return False
        self._round_ids.update(offer.states)
        return self._complete_round(offer.key, now_s)

    def offer_keyed(self, samples: Iterable[tuple[str, Sample, int | None]], *, now_s: float) -> bool:
        """:meth:`offer_states` with each sample's :func:`round_key` worked out once by the caller (the
        hub offers one batch to every subscription of its mission)."""
        if "state" not in self.channels:
            return False
        completed = False
        states, seen = self._states, self._seen_s
        for uav_id, sample, key in samples:
            states[uav_id] = sample
            seen[uav_id] = now_s
            if key is None or not self._enter_round(key, now_s):
                continue
            self._round_ids.add(uav_id)
            completed = self._complete_round(key, now_s) or completed
        return completed

    def _enter_round(self, key: int, now_s: float) -> bool:
        """Move the rounds to a sample of round ``key`` offered at ``now_s``; False if it is a late
        sample of an older round (it counts in none)."""
        newest = self._round_key
        if newest is not None and key < newest:
            if now_s - self._round_seen_s <= EXPECT_WINDOW_S:
                return False  # a late sample of an older round
            # the newest round has gone silent (its one UAV far ahead stopped, or the clock went
            # back): the rounds start again from this sample's
            newest = self._flushed_key = self._round_every_s = None
            self._starts.clear()
        if key != newest:
            if newest is not None:
                self._round_every_s = (key - newest) / _ROUND_KEYS_PER_S
            self._round_key = key
            self._new_rounds += 1
            self._starts.append(now_s)
            self._round_ids = set()
            self._previous_done_s, self._round_done_s = self._round_done_s, None
        self._round_seen_s = now_s
        return True

    def _complete_round(self, key: int, now_s: float) -> bool:
        """Whether the round just offered to completed now and wakes the client (module docstring)."""
        if self._round_done_s is None and key != self._flushed_key and len(self._round_ids) >= self._expected > 0:
            self._round_done_s = now_s
            return self._rounds_on
        return False

    def offer_event(self, event: Mapping[str, Any]) -> int:
        """Hold ``event`` for the next flush; returns how many older events were dropped to make room (0 or 1)."""
        if "events" not in self.channels:
            return 0
        dropped = 0
        if len(self._events) >= self._max_events:
            self._events.popleft()
            self.unreported_drops += 1
            dropped = 1
        self._events.append(event)
        return dropped

    def offer_metrics(self, metrics: Mapping[str, Any]) -> None:
        """The latest metrics replace any pending ones."""
        if "metrics" in self.channels:
            self._metrics = metrics

    def due(self, now_s: float) -> bool:
        """True when a flush is due at monotonic time ``now_s`` (never before :attr:`next_due_s`)."""
        return now_s >= self.wake_s()

    def wake_s(self) -> float:
        """The monotonic time the flush becomes due unless a round completes first (module docstring)."""
        scheduled_s = self.next_due_s
        if self._expected == 0 or self._round_key is None or not self._rounds_on:
            return scheduled_s  # no UAV to wait for, or samples not in rounds: the schedule alone
        period_s = self.period_s
        if self._round_key == self._flushed_key:  # nothing new since the last flush but late samples of its
            return scheduled_s + period_s  # round, events or metrics: they ride with the next round
        hold_s = HOLD_PERIODS * period_s
        done_s = self._round_done_s if self._round_done_s is not None else self._previous_done_s
        if done_s is None:  # no round complete since the last flush: wait a little for the newest one
            return scheduled_s + hold_s
        allowed_s = scheduled_s - CATCH_UP_PERIODS * period_s if self._follows_flushed() else scheduled_s
        if done_s >= allowed_s - MAX_AGE_PERIODS * period_s:  # complete and fresh: send it
            return allowed_s
        # complete but old: the next round is due at done_s + every; wait for it if it is that close
        every_s = self._round_every_s
        if every_s is None or done_s + every_s > allowed_s + period_s:
            return allowed_s
        return max(allowed_s, min(allowed_s + period_s, done_s + every_s + hold_s))

    def _follows_flushed(self) -> bool:
        """Whether the newest round may catch up on the schedule: it is the one right after the previous
        frame's, and the rounds come no faster than the rate (the last :data:`PACE_ROUNDS` gaps between
        round starts add up to that many periods less one; faster ones would only send frames at uneven gaps)."""
        if self._flushed_key is None or self._new_rounds != 1 or len(self._starts) <= PACE_ROUNDS:
            return False
        return self._starts[-1] - self._starts[0] >= (PACE_ROUNDS - 1) * self.period_s

    def flush(self, now_s: float) -> list[dict[str, Any]]:
        """The messages due at ``now_s`` (state frame, events, metrics), or [] when not due or nothing pending.

        A due flush moves the schedule (:attr:`next_due_s`) one period (``1 / max_rate_hz``) past
        itself, or past the moment the flush became due if that is later — past ``now_s`` if the
        flush leaves more than :data:`FLUSH_SLACK_S` after that — whether or not it had anything
        to send: so the ticker's own lateness does not push every later frame later (frames would
        drift behind their rounds by it, ~1 ms a frame), a frame sent early (a catching-up round,
        module docstring) takes its period from the schedule, not from its own time, and n
        flushes span at least ``(n - 1)`` periods less :data:`CATCH_UP_PERIODS` of one and the slack.
        """
        became_due_s = self.wake_s()
        if now_s < became_due_s:
            return []
        if self._round_done_s is not None and self._round_done_s > became_due_s:
            became_due_s = self._round_done_s  # sent on its round's completion, after it was allowed
        sent_s = became_due_s if now_s - became_due_s <= FLUSH_SLACK_S else now_s
        self.next_due_s = max(self.next_due_s, sent_s) + self.period_s
        self._expect(now_s)
        out: list[dict[str, Any]] = []
        if self._states:
            states = self._states
            out.append(wm.state_frame(self.mission_id, list(map(states.__getitem__, sorted(states)))))
            self._states = {}
        while self._events:
            out.append(wm.event_frame(self.mission_id, self._events.popleft()))
        if self._metrics is not None:
            out.append(wm.metrics_frame(self.mission_id, self._metrics))
            self._metrics = None
        return out

    def take_unreported_drops(self) -> int:
        """Events dropped since the last call (for the client's ``dropped`` notice)."""
        n, self.unreported_drops = self.unreported_drops, 0
        return n

    def _expect(self, now_s: float) -> None:
        """At a flush: count the UAVs expected in the next round, forget those silent too long."""
        since_s = now_s - EXPECT_WINDOW_S
        seen = self._seen_s
        if seen and min(seen.values()) < since_s:  # one C pass when, as usual, nobody went silent
            for uav_id in [u for u, t in seen.items() if t < since_s]:
                del seen[uav_id]
        self._expected = len(seen)
        if self._states:  # rounds are worth waiting for when at least half of a frame is one instant
            self._rounds_on = 2 * len(self._round_ids) >= len(self._states)
        self._flushed_key = self._round_key
        self._new_rounds = 0
        self._round_done_s = self._previous_done_s = None  # what completed before this flush is in its frame


def round_key(sample: Sample) -> int | None:
    """The round of a sample: its ``t_s`` in whole milliseconds, or None without a finite ``t_s``."""
    # a struct (the live path's UavState) is asked first: an ABC isinstance costs ~0.5 us a state
    t_s = getattr(sample, "t_s", None) if isinstance(sample, msgspec.Struct) else sample.get("t_s")
    if (type(t_s) is not float and not isinstance(t_s, int | float)) or not math.isfinite(t_s):
        return None
    return round(t_s * _ROUND_KEYS_PER_S)


class OutQueue:
    """The messages waiting for one socket (module docstring); items are ``(op, mission_id | None, text)``."""

    def __init__(self, size: int, *, control_size: int = CONTROL_LANE_SIZE, event_size: int | None = None) -> None:
        """Lane bounds: ``size`` state and metrics frames, ``event_size`` events (default ``size``), replies."""
        events = size if event_size is None else event_size
        if size < 1 or control_size < 1 or events < 1:
            raise ValueError(f"queue sizes must be >= 1, got {size}, {events} and {control_size}")
        self.size = size
        self.event_size = events
        self._data: deque[_Item] = deque()
        self._events: deque[_Item] = deque()
        self._control: deque[_Item] = deque()
        self._control_size = control_size
        self._seq = 0  # arrival order across the event and data lanes
        self._drops: Counter[tuple[str, str | None]] = Counter()  # (op, mission_id) -> dropped, unreported

    def __len__(self) -> int:
        return len(self._data) + len(self._events) + len(self._control)

    @property
    def unreported_drops(self) -> int:
        """Messages dropped since the last ``dropped`` notice."""
        return sum(self._drops.values())

    def put_control(self, op: str, text: str) -> int:
        """Queue an ack, error or pong; returns the number of messages dropped to make room (0 or 1)."""
        return self._put(self._control, self._control_size, (0, op, None, text))

    def put_event(self, mission_id: str | None, text: str, *, op: str = "event") -> int:
        """Queue an event frame (its own lane: state frames never push one out); returns the drops (0 or 1)."""
        return self._put(self._events, self.event_size, self._item(op, mission_id, text))

    def put_data(self, op: str, mission_id: str, text: str) -> int:
        """Queue a state or metrics frame of ``mission_id``; returns the number dropped to make room (0 or 1)."""
        return self._put(self._data, self.size, self._item(op, mission_id, text))

    def add_drops(self, count: int, *, op: str = "event", mission_id: str | None = None) -> None:
        """Count messages dropped before they reached this queue (a subscription's held events)."""
        if count:
            self._drops[(op, mission_id)] += count

    def _item(self, op: str, mission_id: str | None, text: str) -> _Item:
        self._seq += 1
        return (self._seq, op, mission_id, text)

    def _put(self, lane: deque[_Item], size: int, item: _Item) -> int:
        dropped = 0
        if len(lane) >= size:
            _, op, mission_id, _ = lane.popleft()
            self._drops[(op, mission_id)] += 1
            dropped = 1
        lane.append(item)
        return dropped

    def purge(self, mission_id: str) -> int:
        """Forget the queued frames of ``mission_id`` (after an unsubscribe); returns how many."""
        before = len(self._data) + len(self._events)
        self._data = deque(item for item in self._data if item[2] != mission_id)
        self._events = deque(item for item in self._events if item[2] != mission_id)
        return before - len(self._data) - len(self._events)

    def pop(self) -> tuple[str, str] | None:
        """The next ``(op, text)`` to send: a pending ``dropped`` notice, then control, then events and
        data frames in the order they were queued; None if empty."""
        if self._drops:
            text = wm.encode(wm.dropped_notice(self._drops))
            self._drops = Counter()
            return "dropped", text
        if self._control:
            lane = self._control
        elif self._events and (not self._data or self._events[0][0] < self._data[0][0]):
            lane = self._events
        elif self._data:
            lane = self._data
        else:
            return None
        _, op, _, text = lane.popleft()
        return op, text
