"""The WebSocket fan-out hub (DESIGN §5): mission state, events and metrics to browser clients.

Producers — the ground station's manager thread and its asyncio fan-out task — call
:meth:`Hub.publish_states`, :meth:`Hub.publish_events` / :meth:`Hub.publish_event` and
:meth:`Hub.publish_metrics` from any thread. They only take one short lock and update the
coalescing buffers of the subscribed clients (:class:`server.hub.buffers.Subscription`): no
I/O, never a wait on a client. Their one event-loop call: when an offer completes a round of a
mission's states (:mod:`server.hub.buffers`), the client's ticker is woken with
``call_soon_threadsafe`` so the frame leaves as soon as it is allowed.

Each connection (:meth:`Hub.serve`) runs three tasks on the event loop:

- *reader* — parses and validates client messages (:mod:`server.hub.messages`); a bad message
  gets an ``error`` and the connection stays open; a message over ``max_message_bytes`` closes
  it with 1009, more than ``flood_messages_per_s`` messages within one second with 1008;
- *ticker* — flushes each subscription when due (at most ``max_rate_hz`` times a second, the
  client's rate clamped to the hub's) into the client's bounded :class:`~server.hub.buffers.OutQueue`;
- *sender* — writes that queue to the socket. A slow client only fills its own queue, which
  drops its oldest frames — state frames push out state frames, never events
  (:class:`~server.hub.buffers.OutQueue`) — and then tells it ``{"op": "dropped", "count": N, ...}``
  with the kinds and missions dropped.

:meth:`Hub.publish_station_events` feeds the *station channel* (``subscribe_station``): every
mission's lifecycle and the ``uav.*`` events of UAVs in no mission, chosen by
:func:`server.services.events.for_station`.

Whichever task ends first ends the connection: the others are cancelled and awaited, the
client is unregistered, and the socket is closed (bounded in time) unless the peer closed it.
:meth:`Hub.close` closes every connection with 1001 (going away); call it from the event loop
that runs :meth:`Hub.serve`.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import threading
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import msgspec

from server.clock import Clock, SystemClock
from server.hub import messages as wm
from server.hub.batch import batch_round, state_ids
from server.hub.buffers import OutQueue, RoundOffer, Subscription
from server.hub.client import (
    _GONE,
    CLOSE_GOING_AWAY,
    CLOSE_INTERNAL_ERROR,
    CLOSE_POLICY_VIOLATION,
    CLOSE_TOO_BIG,
    Client,
    WebSocketLike,
    closed_under_us,
)

__all__ = [
    "CLOSE_GOING_AWAY",
    "CLOSE_INTERNAL_ERROR",
    "CLOSE_POLICY_VIOLATION",
    "CLOSE_TOO_BIG",
    "Hub",
    "WebSocketLike",
]

log = logging.getLogger("skyring.server.hub")

MAX_SUBSCRIPTIONS = 64
"""Missions one connection may subscribe to at once."""
_IDLE_TICK_S = 0.25  # the ticker's longest sleep (it is woken early by a new subscription)
_MIN_TICK_S = 0.001
_CLOSE_TIMEOUT_S = 2.0  # a close frame to a client that does not read may never be written
_CLOSE_ALL_TIMEOUT_S = 5.0


class Hub:
    """Fan-out of mission data to WebSocket clients (module docstring; DESIGN §5)."""

    def __init__(
        self,
        *,
        version: str,
        max_rate_hz: float = 10.0,
        queue_size: int = 256,
        max_message_bytes: int = 65536,
        flood_messages_per_s: int = 50,
        mission_exists: Callable[[str], bool] | None = None,
        clock: Clock | None = None,
        session_id: str | None = None,
    ) -> None:
        """Limits: ``max_rate_hz`` frames per second per subscription (0 < rate ≤ 10, DESIGN §5),
        ``queue_size`` messages per client, ``max_message_bytes`` per client message,
        ``flood_messages_per_s`` client messages in any one second. ``mission_exists`` (cheap,
        non-blocking) refuses subscriptions to unknown missions; ``clock`` gives monotonic seconds
        and the wall clock of ``server_time_ns``; ``session_id`` names this server run (default: random).
        """
        if not (math.isfinite(max_rate_hz) and 0.0 < max_rate_hz <= 10.0):
            raise ValueError(f"max_rate_hz must be in (0, 10] frames per second, got {max_rate_hz}")
        for name, value in (
            ("queue_size", queue_size),
            ("max_message_bytes", max_message_bytes),
            ("flood_messages_per_s", flood_messages_per_s),
        ):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        self.version = version
        self.session_id = session_id or uuid.uuid4().hex
        self.max_rate_hz = float(max_rate_hz)
        self.queue_size = queue_size
        self.max_message_bytes = max_message_bytes
        self.flood_messages_per_s = flood_messages_per_s
        self._mission_exists = mission_exists
        self._clock: Clock = clock or SystemClock()
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._clients: dict[int, Client] = {}
        self._by_mission: dict[str, dict[int, Subscription]] = {}
        self._closing = False
        self._station_clients: dict[int, Client] = {}
        self._counts = {
            "messages_sent": 0,
            "dropped": 0,
            "events_dropped": 0,
            "replies_dropped": 0,
            "closed_flood": 0,
            "closed_too_big": 0,
            "errors_sent": 0,
        }

    # -- producers (any thread) -------------------------------------------------------------

    def publish_states(self, mission_id: str, samples: Sequence[Mapping[str, Any] | msgspec.Struct]) -> None:
        """UAV states of ``mission_id``: JSON-ready dicts with ``uav_id``, ``seq``, ``t_s``, ``x_m``, ..., or
        :class:`protocol.UavState` structs (sent as on the wire)."""
        ids, structs = state_ids(samples)  # raises for a sample without a uav_id string
        if mission_id not in self._by_mission:  # unlocked peek: cheap when nobody watches
            return
        # dicts are copied (the caller may reuse them); wire structs are immutable and kept as they are;
        # each sample's round is worked out once for every subscription, and a batch of one round (the
        # usual case) is offered to each as a whole
        objs = list(samples) if structs else [dict(s) if isinstance(s, Mapping) else s for s in samples]
        key, keys = batch_round(objs, structs=structs)
        now_s = self._clock.monotonic_s()
        offer = RoundOffer(ids, objs, key, now_s=now_s) if key is not None else None
        items = [] if offer is not None else list(zip(ids, objs, keys, strict=True))
        completed: list[Client] = []
        with self._lock:
            for client_id, sub in self._by_mission.get(mission_id, {}).items():
                woke = sub.offer_round(offer) if offer is not None else sub.offer_keyed(items, now_s=now_s)
                if woke:
                    completed.append(self._clients[client_id])  # indexed only while registered
        for client in completed:
            self._wake_ticker(client)

    def publish_event(self, mission_id: str, event: Mapping[str, Any]) -> None:
        """One event of ``mission_id``; delivered to every subscriber of ``events``, in order, never coalesced."""
        self.publish_events(mission_id, (event,))

    def publish_events(self, mission_id: str, events: Iterable[Mapping[str, Any]]) -> None:
        """Several events of ``mission_id`` under one lock (same rules as :meth:`publish_event`)."""
        if mission_id not in self._by_mission:
            return
        copies = [dict(e) for e in events]
        with self._lock:
            for sub in self._by_mission.get(mission_id, {}).values():
                for event in copies:
                    dropped = sub.offer_event(event)
                    self._counts["dropped"] += dropped
                    self._counts["events_dropped"] += dropped

    def publish_station_events(self, events: Iterable[Mapping[str, Any]]) -> None:
        """Events of the station channel (a mission's lifecycle, a UAV of no mission) to every client
        subscribed to it, in order, never coalesced; at most ``queue_size`` held per client between ticks."""
        if not self._station_clients:  # unlocked peek: cheap when nobody watches
            return
        copies = [dict(e) for e in events]
        woken: list[Client] = []
        with self._lock:
            for client in self._station_clients.values():
                dropped = client.hold_station(copies, self.queue_size)
                self._counts["dropped"] += dropped
                self._counts["events_dropped"] += dropped
                woken.append(client)
        for client in woken:
            self._wake_ticker(client)

    def publish_metrics(self, mission_id: str, metrics: Mapping[str, Any]) -> None:
        """The latest metrics of ``mission_id``; at most one metrics frame per subscription flush."""
        if mission_id not in self._by_mission:
            return
        copy = dict(metrics)
        with self._lock:
            for sub in self._by_mission.get(mission_id, {}).values():
                sub.offer_metrics(copy)

    @staticmethod
    def _wake_ticker(client: Client) -> None:
        """Wake a client's ticker from any thread (a round completed); a no-op once its loop is closed."""
        loop = client.loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closed: the connection is gone anyway
            loop.call_soon_threadsafe(client.wake_ticker.set)

    # -- introspection ----------------------------------------------------------------------

    def stats(self) -> dict[str, int]:
        """Counters since start: clients (now), messages_sent, dropped (frames for slow clients: state,
        metrics, events), events_dropped (the events among them), replies_dropped (acks, errors,
        pongs of a client that asks faster than it reads), closed_flood, closed_too_big, errors_sent."""
        with self._lock:
            return {"clients": len(self._clients), **self._counts}

    def subscribers(self, mission_id: str) -> int:
        """How many connections are subscribed to ``mission_id`` now."""
        with self._lock:
            return len(self._by_mission.get(mission_id, {}))

    # -- connections (event loop) -----------------------------------------------------------

    async def serve(self, websocket: WebSocketLike, principal_name: str, *, role: str | None = None) -> None:
        """Run one accepted connection until it closes (module docstring); never raises for a client's doing.
        ``role``: the principal's (shown in ``server_info``)."""
        client = Client(
            id=next(self._ids),
            principal=principal_name,
            queue=OutQueue(self.queue_size),
            loop=asyncio.get_running_loop(),
            role=role,
        )
        with self._lock:
            closing = self._closing
            if not closing:
                self._clients[client.id] = client
        if closing:
            await self._close_socket(websocket, CLOSE_GOING_AWAY, "server shutting down")
            return
        info = wm.server_info(
            self.version,
            max_rate_hz=self.max_rate_hz,
            queue_size=self.queue_size,
            max_message_bytes=self.max_message_bytes,
            role=role,
            session_id=self.session_id,
            server_time_ns=self._clock.wall_ns(),
        )
        client.queue.put_control("server_info", wm.encode(info))
        tasks = [
            asyncio.create_task(self._read(client, websocket), name=f"ws-{client.id}-reader"),
            asyncio.create_task(self._tick(client), name=f"ws-{client.id}-ticker"),
            asyncio.create_task(self._send(client, websocket), name=f"ws-{client.id}-sender"),
            asyncio.create_task(client.stop.wait(), name=f"ws-{client.id}-stop"),
        ]
        log.info("ws client %d (%s) connected", client.id, principal_name)
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            results = await asyncio.gather(*tasks, return_exceptions=True)
            self._forget(client)
            for task, result in zip(tasks, results, strict=True):
                if isinstance(result, _GONE):
                    log.debug("ws client %d: %s ended: %r", client.id, task.get_name(), result)
                elif isinstance(result, BaseException) and not isinstance(result, asyncio.CancelledError):
                    log.error("ws client %d: %s failed", client.id, task.get_name(), exc_info=result)
                    client.request_close(CLOSE_INTERNAL_ERROR, "internal error")
            if not client.peer_closed:
                await self._close_socket(websocket, client.close_code or 1000, client.close_reason)
            client.finished.set()
            log.info("ws client %d (%s) gone (close code %s)", client.id, principal_name, client.close_code)

    async def close(self) -> None:
        """Close every connection with 1001 and refuse new ones; waits (bounded) until they are gone."""
        with self._lock:
            self._closing = True
            clients = list(self._clients.values())
        for client in clients:
            client.request_close(CLOSE_GOING_AWAY, "server shutting down")
        waits = [asyncio.create_task(c.finished.wait()) for c in clients]
        if waits:
            _, pending = await asyncio.wait(waits, timeout=_CLOSE_ALL_TIMEOUT_S)
            for task in pending:
                task.cancel()
            await asyncio.gather(*waits, return_exceptions=True)

    # -- internals --------------------------------------------------------------------------

    def _forget(self, client: Client) -> None:
        with self._lock:
            self._clients.pop(client.id, None)
            self._station_clients.pop(client.id, None)
            for mission_id in client.subs:
                self._unindex(mission_id, client.id)
            client.subs.clear()

    def _unindex(self, mission_id: str, client_id: int) -> None:
        subs = self._by_mission.get(mission_id)
        if subs is not None:
            subs.pop(client_id, None)
            if not subs:
                del self._by_mission[mission_id]

    async def _close_socket(self, websocket: WebSocketLike, code: int, reason: str) -> None:
        try:
            await asyncio.wait_for(websocket.close(code, reason), _CLOSE_TIMEOUT_S)
        except (TimeoutError, *_GONE) as e:  # the peer is gone or not reading: nothing more to do
            log.debug("ws close %d not delivered: %r", code, e)
        except RuntimeError as e:
            if not closed_under_us(e):
                raise
            log.debug("ws close %d not sent: the server closed the connection already (%s)", code, e)

    def _reply(self, client: Client, message: dict[str, Any]) -> None:
        dropped = client.queue.put_control(str(message["op"]), wm.encode(message))
        if dropped:  # not frames for a slow client: a client asking faster than it reads
            with self._lock:
                self._counts["replies_dropped"] += dropped
        client.wake_sender.set()

    async def _read(self, client: Client, websocket: WebSocketLike) -> None:
        while True:
            message = await websocket.receive()
            kind = message.get("type")
            if kind == "websocket.disconnect":
                client.peer_closed = True
                return
            if kind != "websocket.receive":
                continue
            if client.flooding(self._clock.monotonic_s(), self.flood_messages_per_s):
                with self._lock:
                    self._counts["closed_flood"] += 1
                client.request_close(
                    CLOSE_POLICY_VIOLATION, f"more than {self.flood_messages_per_s} messages in one second"
                )
                return
            text: str | None = message.get("text")
            data: bytes | None = message.get("bytes")
            size = len(text.encode()) if text is not None else len(data or b"")
            if size > self.max_message_bytes:
                with self._lock:
                    self._counts["closed_too_big"] += 1
                client.request_close(CLOSE_TOO_BIG, f"message of {size} bytes, at most {self.max_message_bytes}")
                return
            if text is None:
                self._reply(client, wm.error("binary frames are not accepted: send JSON text"))
                continue
            try:
                request = wm.parse_client_message(text)
            except wm.ProtocolError as e:
                self._reply(client, wm.error(str(e)))
                continue
            self._handle(client, request)

    def _handle(self, client: Client, request: wm.ClientMessage) -> None:
        if isinstance(request, wm.Ping):
            self._reply(client, wm.pong(session_id=self.session_id, server_time_ns=self._clock.wall_ns()))
        elif isinstance(request, wm.StationSubscription):
            self._station(client, on=request.on)
        elif isinstance(request, wm.Unsubscribe):
            self._unsubscribe(client, request.mission_id)
        else:
            self._subscribe(client, request)

    def _subscribe(self, client: Client, request: wm.Subscribe) -> None:
        mission_id = request.mission_id
        if mission_id not in client.subs and len(client.subs) >= MAX_SUBSCRIPTIONS:
            self._reply(client, wm.error(f"at most {MAX_SUBSCRIPTIONS} missions per connection"))
            return
        if not self._known(client, mission_id):
            return
        rate = min(request.max_rate_hz or self.max_rate_hz, self.max_rate_hz)
        now_s = self._clock.monotonic_s()
        with self._lock:
            sub = client.subs.get(mission_id)
            if sub is None:
                sub = Subscription(
                    mission_id, request.channels, max_rate_hz=rate, max_events=self.queue_size, now_s=now_s
                )
                client.subs[mission_id] = sub
                self._by_mission.setdefault(mission_id, {})[client.id] = sub
            else:
                sub.update(request.channels, max_rate_hz=rate)
        self._reply(client, wm.subscribed(mission_id, request.channels, rate))
        client.wake_ticker.set()

    def _known(self, client: Client, mission_id: str) -> bool:
        """Ask ``mission_exists``; on False or on its failure (logged) the client gets an error."""
        if self._mission_exists is None:
            return True
        try:
            exists = self._mission_exists(mission_id)
        except Exception:  # a failing lookup must not end the connection; the client is told
            log.exception("mission_exists(%r) failed", mission_id)
            self._reply(client, wm.error(f"could not look up mission {mission_id!r}, try again"))
            return False
        if not exists:
            self._reply(client, wm.error(f"no mission {mission_id!r}"))
        return bool(exists)

    def _station(self, client: Client, *, on: bool) -> None:
        with self._lock:
            was = client.station
            client.station = on
            if on:
                self._station_clients[client.id] = client
            else:
                self._station_clients.pop(client.id, None)
                client.station_events.clear()
        if on:
            self._reply(client, wm.station_subscribed())
        elif not was:
            self._reply(client, wm.error("not subscribed to the station channel"))

    def _unsubscribe(self, client: Client, mission_id: str) -> None:
        with self._lock:
            sub = client.subs.pop(mission_id, None)
            if sub is not None:
                self._unindex(mission_id, client.id)
        if sub is None:
            self._reply(client, wm.error(f"not subscribed to mission {mission_id!r}"))
            return
        client.queue.purge(mission_id)

    async def _tick(self, client: Client) -> None:
        while True:
            client.wake_ticker.clear()
            now_s = self._clock.monotonic_s()
            with self._lock:
                batches = [(sub.mission_id, sub.flush(now_s)) for sub in client.subs.values() if sub.due(now_s)]
                shared = frozenset(m for m, _ in batches if len(self._by_mission.get(m, ())) > 1)
                held_drops = [(sub.mission_id, sub.take_unreported_drops()) for sub in client.subs.values()]
                next_due_s = min((sub.wake_s() for sub in client.subs.values()), default=now_s + _IDLE_TICK_S)
                station, station_drops = client.take_station()
            queue_drops, event_drops = client.enqueue(batches, held_drops, station, station_drops, shared)
            if queue_drops or event_drops:
                with self._lock:
                    self._counts["dropped"] += queue_drops + event_drops
                    self._counts["events_dropped"] += event_drops
            if len(client.queue) or client.queue.unreported_drops:
                client.wake_sender.set()
            sleep_s = min(max(next_due_s - now_s, _MIN_TICK_S), _IDLE_TICK_S)
            try:
                async with asyncio.timeout(sleep_s):
                    await client.wake_ticker.wait()
            except TimeoutError:
                pass

    async def _send(self, client: Client, websocket: WebSocketLike) -> None:
        while True:
            item = client.queue.pop()
            if item is None:
                client.wake_sender.clear()
                await client.wake_sender.wait()
                continue
            op, text = item
            if not await client.send(websocket, text):
                return
            with self._lock:
                self._counts["messages_sent"] += 1
                if op == "error":
                    self._counts["errors_sent"] += 1
