"""The WebSocket half of tests/resilience/test_payload_fuzz.py: hypothesis client frames to a live
``skyring serve``, each answered as docs/api.md (WebSocket) documents, while a healthy client reads.

The expected answer of a frame is worked out before it is sent (:class:`Expectation`): the hub's own
parser (:func:`server.hub.messages.parse_client_message`) names the error detail of a refused
message, and the connection's state (subscribed missions, the station channel) says what a valid one
gets — ``pong``, ``subscribed``, an ``error`` (unknown mission, not subscribed) or nothing (an
unsubscribe that worked). Each frame is followed by a ``ping``: everything the server answers up to
that ping's ``pong`` is the frame's answer. Frames are paced under the hub's flood limit (50 in a
second) so that limit never closes the fuzzing client; a frame over ``max_message_bytes`` must close
it with 1009 (it then reconnects).
"""

from __future__ import annotations

import json
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

from hypothesis import given, settings
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection

from server.hub import messages as wm
from tests.integration.system.conftest import System
from tests.resilience.fuzz_payloads import WsFrame, ws_frames
from tests.resilience.ws_clients import DATA_OPS, HealthyClient, open_ws

__all__ = ["Expectation", "fuzz_websocket"]

MAX_MESSAGE_BYTES = 64 * 1024  # SKYRING_WS_MAX_MESSAGE_BYTES's default (server.settings)
PACE_MESSAGES_PER_S = 40  # under the hub's 50
CLOSE_TOO_BIG = 1009
Answer = list[tuple[str, str | None]]
"""Expected replies: (op, error detail or None)."""


@dataclass
class Expectation:
    """What the server must answer to a frame, given the connection's state (module docstring)."""

    mission_id: str
    subs: set[str] = field(default_factory=set)
    station: bool = False

    def answer(self, frame: WsFrame) -> tuple[str, Answer | None]:
        """``(label, replies)``; replies None: the connection must be closed with 1009."""
        size = len(frame) if isinstance(frame, bytes) else len(frame.encode())
        if size > MAX_MESSAGE_BYTES:
            return "oversize", None
        if isinstance(frame, bytes):
            return "binary", [("error", "binary frames are not accepted: send JSON text")]
        try:
            request = wm.parse_client_message(frame)
        except wm.ProtocolError as e:
            return "refused", [("error", str(e))]
        if isinstance(request, wm.Ping):
            return "ping", [("pong", None)]
        if isinstance(request, wm.StationSubscription):
            was, self.station = self.station, request.on
            if request.on:
                return "subscribe_station", [("subscribed", None)]
            return "unsubscribe_station", [] if was else [("error", "not subscribed to the station channel")]
        if isinstance(request, wm.Unsubscribe):
            if request.mission_id in self.subs:
                self.subs.discard(request.mission_id)
                return "unsubscribe", []
            return "unsubscribe", [("error", f"not subscribed to mission {request.mission_id!r}")]
        if request.mission_id == self.mission_id:
            self.subs.add(request.mission_id)
            return "subscribe", [("subscribed", None)]
        return "subscribe", [("error", f"no mission {request.mission_id!r}")]


class _Paced:
    """A fuzzing connection that never sends more than :data:`PACE_MESSAGES_PER_S` in a second."""

    def __init__(self, system: System, mission_id: str) -> None:
        self.system = system
        self.expect = Expectation(mission_id)
        self.sent_s: deque[float] = deque()
        self.ws = self._connect()

    def _connect(self) -> ClientConnection:
        ws = open_ws(self.system)
        assert json.loads(ws.recv(timeout=20))["op"] == "server_info"
        self.expect = Expectation(self.expect.mission_id)
        return ws

    def send(self, frame: WsFrame) -> None:
        now = time.monotonic()
        while self.sent_s and self.sent_s[0] <= now - 1.1:
            self.sent_s.popleft()
        if len(self.sent_s) >= PACE_MESSAGES_PER_S:
            time.sleep(max(0.0, self.sent_s[0] + 1.1 - now))
        self.sent_s.append(time.monotonic())
        self.ws.send(frame)

    def replies_until_pongs(self, pongs: int, timeout_s: float = 15.0) -> Answer:
        """Every reply (no data frame) up to the ``pongs``-th pong, in order."""
        out: Answer = []
        end = time.monotonic() + timeout_s
        while sum(op == "pong" for op, _ in out) < pongs:
            msg = json.loads(self.ws.recv(timeout=max(end - time.monotonic(), 0.01)))
            if msg["op"] not in DATA_OPS:
                out.append((msg["op"], msg.get("detail")))
        return out

    def closed_with(self, timeout_s: float = 15.0) -> int | None:
        """Read until the server closes; its close code. Then connect again."""
        end = time.monotonic() + timeout_s
        code: int | None = None
        try:
            while time.monotonic() < end:
                self.ws.recv(timeout=max(end - time.monotonic(), 0.01))
        except ConnectionClosed as e:
            code = e.rcvd.code if e.rcvd is not None else None
        self.ws.close()
        self.ws = self._connect()
        return code

    def check(self, frame: WsFrame) -> str:
        """Send ``frame`` and check the answer; its label."""
        label, expected = self.expect.answer(frame)
        self.send(frame)
        if expected is None:
            assert self.closed_with() == CLOSE_TOO_BIG, label
            return label
        self.send('{"op": "ping"}')
        got = self.replies_until_pongs(1 + sum(op == "pong" for op, _ in expected))
        want = [*expected, ("pong", None)]
        assert [(op, d if op == "error" else None) for op, d in got] == want, (frame[:200], got, want)
        return label


def fuzz_websocket(system: System, mission_id: str, examples: int, base: Any) -> dict[str, Any]:
    """Fuzz the WebSocket of ``system`` (module docstring) with ``examples`` frames under the
    hypothesis settings ``base``; the figures for the RESILIENCE line."""
    healthy = HealthyClient(system, mission_id)
    client = _Paced(system, mission_id)
    labels: Counter[str] = Counter()
    t0 = time.monotonic()
    try:

        @settings(base, max_examples=examples)
        @given(ws_frames([mission_id], max_message_bytes=MAX_MESSAGE_BYTES))
        def one(frame: WsFrame) -> None:
            labels[client.check(frame)] += 1

        one()
        t1 = time.monotonic()
        window = healthy.window(t0, t1)
    finally:
        client.ws.close()
        healthy.close()
    assert healthy.closed is None, healthy.closed
    assert window["frames"] >= 2.0 * (t1 - t0), window  # the mission's frames come at ~10 Hz
    assert window["max_gap_s"] is not None and window["max_gap_s"] < 5.0, window
    return {"sent": sum(labels.values()), "by_kind": dict(sorted(labels.items())), "healthy_client": window,
            "duration_s": round(t1 - t0, 1)}  # fmt: skip
