"""One WebSocket connection of the hub (:mod:`server.hub.fanout`): its state, its close codes, its queue filling.

:class:`Client` is what the hub keeps per connection; ``subs``, ``station``, ``station_events`` and
``station_drops`` are guarded by the hub's lock, the rest is used on the event loop only.
:meth:`Client.enqueue` puts one tick's frames into the client's lanes
(:class:`~server.hub.buffers.OutQueue`: events in their own lane, state and metrics in the data lane).
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from starlette.websockets import WebSocketDisconnect, WebSocketDisconnected

from server.hub import messages as wm
from server.hub.buffers import OutQueue, Subscription

__all__ = [
    "CLOSE_GOING_AWAY",
    "CLOSE_INTERNAL_ERROR",
    "CLOSE_POLICY_VIOLATION",
    "CLOSE_TOO_BIG",
    "Client",
    "WebSocketLike",
    "closed_under_us",
]

log = logging.getLogger("skyring.server.hub")

CLOSE_GOING_AWAY = 1001
CLOSE_POLICY_VIOLATION = 1008
CLOSE_TOO_BIG = 1009
CLOSE_INTERNAL_ERROR = 1011

_GONE = (OSError, WebSocketDisconnect, WebSocketDisconnected)  # raised by send/receive once the peer is gone
_CLOSED_UNDER_US = (
    "after sending 'websocket.close'",  # uvicorn, once it closed the connection itself
    "once a close message has been sent",  # starlette, the same from its side
)


def closed_under_us(error: RuntimeError) -> bool:
    """Whether ``error`` (from a send or a close) says the ASGI server closed the connection itself.

    uvicorn fails a connection whose peer does not answer its keepalive ping (``ws_ping_interval``,
    ``ws_ping_timeout``: 20 s each by default) with close code 1011 and then refuses every send with
    ``RuntimeError("Unexpected ASGI message 'websocket.send', after sending 'websocket.close'.")``
    (uvicorn 0.3x, both WebSocket implementations). That client is gone, not the hub broken."""
    text = str(error)
    return any(marker in text for marker in _CLOSED_UNDER_US)


class WebSocketLike(Protocol):
    """The part of :class:`starlette.websockets.WebSocket` the hub uses (an accepted connection)."""

    async def receive(self) -> Mapping[str, Any]:
        """The next ASGI message: ``websocket.receive`` (``text`` or ``bytes``) or ``websocket.disconnect``."""
        ...

    async def send_text(self, data: str) -> None: ...

    async def close(self, code: int = 1000, reason: str | None = None) -> None: ...


@dataclass(eq=False)
class Client:
    """One connection's state; ``subs`` is guarded by the hub's lock, the rest is event-loop only."""

    id: int
    principal: str
    queue: OutQueue
    subs: dict[str, Subscription] = field(default_factory=dict)
    wake_sender: asyncio.Event = field(default_factory=asyncio.Event)
    wake_ticker: asyncio.Event = field(default_factory=asyncio.Event)
    stop: asyncio.Event = field(default_factory=asyncio.Event)
    finished: asyncio.Event = field(default_factory=asyncio.Event)
    recent_s: deque[float] = field(default_factory=deque)
    role: str | None = None
    station: bool = False  # subscribed to the station channel (guarded by the hub's lock)
    station_events: deque[dict[str, Any]] = field(default_factory=deque)  # held for the ticker (lock)
    station_drops: int = 0  # station events dropped while held (lock)
    loop: asyncio.AbstractEventLoop | None = None
    close_code: int | None = None
    close_reason: str = ""
    peer_closed: bool = False

    def request_close(self, code: int, reason: str) -> None:
        if self.close_code is None:
            self.close_code, self.close_reason = code, reason
        self.stop.set()

    async def send(self, websocket: WebSocketLike, text: str) -> bool:
        """Send ``text``; False when the ASGI server closed the connection under the hub
        (:func:`closed_under_us`): the client is then gone, with nothing more to send, not even a close."""
        try:
            await websocket.send_text(text)
        except RuntimeError as e:
            if not closed_under_us(e):
                raise
            log.info("ws client %d: closed by the server under the hub (%s)", self.id, e)
            self.peer_closed = True
            self.request_close(CLOSE_INTERNAL_ERROR, "closed by the ASGI server (keepalive timeout)")
            return False
        return True

    def flooding(self, now_s: float, limit: int) -> bool:
        """Count a client message at monotonic ``now_s``; True when more than ``limit`` came within 1 s."""
        recent = self.recent_s
        recent.append(now_s)
        while recent and recent[0] <= now_s - 1.0:
            recent.popleft()
        return len(recent) > limit

    def hold_station(self, events: Iterable[dict[str, Any]], limit: int) -> int:
        """Hold station events for the ticker, at most ``limit`` (the oldest dropped); returns the drops (hub lock)."""
        held, dropped = self.station_events, 0
        for event in events:
            if len(held) >= limit:
                held.popleft()
                dropped += 1
            held.append(event)
        self.station_drops += dropped
        return dropped

    def take_station(self) -> tuple[list[dict[str, Any]], int]:
        """The held station events and the count dropped while held, both reset (hub lock)."""
        events, self.station_events = list(self.station_events), deque()
        dropped, self.station_drops = self.station_drops, 0
        return events, dropped

    def enqueue(
        self,
        batches: Iterable[tuple[str, Sequence[Mapping[str, Any]]]],
        held_drops: Iterable[tuple[str, int]],
        station: Iterable[Mapping[str, Any]],
        station_drops: int,
        shared: frozenset[str] = frozenset(),
    ) -> tuple[int, int]:
        """Queue one tick's flushed frames (``(mission_id, messages)``), the station events, and the
        counts of events dropped before the queue; returns ``(data frames, event frames)`` dropped now.
        ``shared``: the missions other clients watch too (their state frames' texts are remembered for
        them, :func:`server.hub.messages.encode`)."""
        queue = self.queue
        for mission_id, n in held_drops:
            queue.add_drops(n, op="event", mission_id=mission_id)
        queue.add_drops(station_drops, op="station_event")
        data_drops = event_drops = 0
        for mission_id, messages in batches:
            for message in messages:
                op = str(message["op"])
                if op == "event":
                    event_drops += queue.put_event(mission_id, wm.encode(message))
                else:
                    data_drops += queue.put_data(op, mission_id, wm.encode(message, shared=mission_id in shared))
        for event in station:
            event_drops += queue.put_event(None, wm.encode(wm.station_event_frame(event)), op="station_event")
        return data_drops, event_drops
