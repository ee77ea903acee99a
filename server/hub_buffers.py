"""Per-client buffers of the WebSocket hub (DESIGN §5): coalescing per subscription, a bounded outgoing queue.

Pure data structures, no I/O and no clock of their own (times are monotonic seconds passed in),
so the rate and drop rules are tested with a fake clock.

:class:`Subscription` — one client's interest in one mission. Producers *offer* data; the
hub's ticker *flushes* it when due: at most one flush every ``1 / max_rate_hz`` seconds, each
giving at most one ``state`` frame with the newest sample per UAV offered since the previous
flush (by arrival), every event offered since (in order, never coalesced; at most
``max_events`` held, the oldest dropped beyond that) and the latest metrics if they changed.
Not thread-safe: the hub calls it under its lock.

:class:`OutQueue` — what is waiting to go out on one socket: a small control lane (acks,
errors, pongs; sent first) and a data lane of ``size`` frames. A full lane drops its oldest
message; drops are counted and reported by :meth:`OutQueue.pop` as one ``dropped`` notice
ahead of the next message. Used from the event loop only.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any, TypeAlias

import msgspec

from server import ws_messages as wm

__all__ = ["CONTROL_LANE_SIZE", "OutQueue", "Subscription"]

Sample: TypeAlias = Mapping[str, Any] | msgspec.Struct
"""A UAV state: a JSON-ready dict or a wire struct (:class:`protocol.UavState`)."""

CONTROL_LANE_SIZE = 32
"""Acks, errors and pongs held for one client; a client that floods us is closed long before."""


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
        self.update(channels, max_rate_hz=max_rate_hz)

    def update(self, channels: Iterable[str], *, max_rate_hz: float) -> None:
        """Change channels and rate (a repeated subscribe); data of channels no longer wanted is discarded."""
        self.channels = frozenset(channels)
        self.max_rate_hz = max_rate_hz
        self.period_s = 1.0 / max_rate_hz
        if "state" not in self.channels:
            self._states.clear()
        if "events" not in self.channels:
            self._events.clear()
        if "metrics" not in self.channels:
            self._metrics = None

    def offer_states(self, samples: Iterable[tuple[str, Sample]]) -> None:
        """``(uav_id, sample)`` pairs; a later sample of a UAV replaces the pending one."""
        if "state" in self.channels:
            for uav_id, sample in samples:
                self._states[uav_id] = sample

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
        """True when a flush is allowed at monotonic time ``now_s``."""
        return now_s >= self.next_due_s

    def flush(self, now_s: float) -> list[dict[str, Any]]:
        """The messages due at ``now_s`` (state frame, events, metrics), or [] when not due or nothing pending.

        A due flush moves the next due time to ``now_s + 1 / max_rate_hz`` whether or not it had
        anything to send, so no two flushes are ever closer than one period.
        """
        if not self.due(now_s):
            return []
        self.next_due_s = now_s + self.period_s
        out: list[dict[str, Any]] = []
        if self._states:
            out.append(wm.state_frame(self.mission_id, [self._states[k] for k in sorted(self._states)]))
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


class OutQueue:
    """The messages waiting for one socket (module docstring); items are ``(op, mission_id | None, text)``."""

    def __init__(self, size: int, *, control_size: int = CONTROL_LANE_SIZE) -> None:
        if size < 1 or control_size < 1:
            raise ValueError(f"queue sizes must be >= 1, got {size} and {control_size}")
        self.size = size
        self._data: deque[tuple[str, str | None, str]] = deque()
        self._control: deque[tuple[str, str | None, str]] = deque()
        self._control_size = control_size
        self.unreported_drops = 0

    def __len__(self) -> int:
        return len(self._data) + len(self._control)

    def put_control(self, op: str, text: str) -> int:
        """Queue an ack, error or pong; returns the number of messages dropped to make room (0 or 1)."""
        return self._put(self._control, self._control_size, (op, None, text))

    def put_data(self, op: str, mission_id: str, text: str) -> int:
        """Queue a frame of ``mission_id``; returns the number of messages dropped to make room (0 or 1)."""
        return self._put(self._data, self.size, (op, mission_id, text))

    def add_drops(self, count: int) -> None:
        """Count messages dropped before they reached this queue (a subscription's held events)."""
        self.unreported_drops += count

    def _put(self, lane: deque[tuple[str, str | None, str]], size: int, item: tuple[str, str | None, str]) -> int:
        dropped = 0
        if len(lane) >= size:
            lane.popleft()
            self.unreported_drops += 1
            dropped = 1
        lane.append(item)
        return dropped

    def purge(self, mission_id: str) -> int:
        """Forget the queued frames of ``mission_id`` (after an unsubscribe); returns how many."""
        before = len(self._data)
        self._data = deque(item for item in self._data if item[1] != mission_id)
        return before - len(self._data)

    def pop(self) -> tuple[str, str] | None:
        """The next ``(op, text)`` to send: a pending ``dropped`` notice, then control, then data; None if empty."""
        if self.unreported_drops:
            text = wm.encode(wm.dropped(self.unreported_drops))
            self.unreported_drops = 0
            return "dropped", text
        lane = self._control or self._data
        if not lane:
            return None
        op, _, text = lane.popleft()
        return op, text
