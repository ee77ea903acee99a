"""WebSocket clients of the resilience tests against a live ``skyring serve`` (docs/api.md, WebSocket).

* :func:`open_ws`: a ``websockets`` (sync) client logged in with the system's admin token;
* :class:`HealthyClient`: subscribed to a mission's state channel on a thread of its own, it reads
  everything and records each state frame's arrival (monotonic s) and its latency (receipt wall
  clock minus the newest ``stamp_ns`` of its samples: the agent's publish to this client, ms);
* :class:`RawClient`: a hand-made client on a plain socket with a small fixed receive buffer, for
  clients that do not read (the kernel holds at most ``rcvbuf`` bytes for it; a library client
  would keep reading into its own queue).
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import socket
import struct
import threading
import time
from collections import Counter
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from tests.integration.system.conftest import ADMIN_TOKEN, System

__all__ = ["DATA_OPS", "HealthyClient", "RawClient", "open_ws", "percentile"]

DATA_OPS = frozenset({"state", "metrics", "event", "station_event", "dropped"})
"""Server frames that are not a reply to one client message."""


def open_ws(system: System, **kwargs: Any) -> ClientConnection:
    url = system.base.replace("http://", "ws://") + "/api/v1/ws"
    headers = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    opening = connect(url, additional_headers=headers, max_size=16 * 2**20, open_timeout=20, **kwargs)
    ws: ClientConnection = opening.__enter__()  # the connection on every version (>= 17.1 warns on a bare connect)
    return ws


def percentile(values: list[float], q: float) -> float | None:
    """The ``q`` quantile (0..1, nearest rank) of ``values``; None when empty."""
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


class HealthyClient:
    """Reads a mission's state frames as fast as they come (module docstring); :meth:`close` ends it."""

    def __init__(self, system: System, mission_id: str) -> None:
        self.ws = open_ws(system)
        assert json.loads(self.ws.recv(timeout=20))["op"] == "server_info"
        self.ws.send(json.dumps({"op": "subscribe", "mission_id": mission_id, "channels": ["state"]}))
        assert json.loads(self.ws.recv(timeout=20))["op"] == "subscribed"
        self.lock = threading.Lock()
        self.frames: list[tuple[float, float]] = []  # (arrival monotonic s, latency ms)
        self.dropped: Counter[str] = Counter()
        """Dropped messages by kind, from the ``dropped`` notices."""
        self.closed: ConnectionClosed | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="healthy-ws", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                text = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed as e:
                self.closed = e
                return
            now_ns, now_s = time.time_ns(), time.monotonic()
            msg = json.loads(text)
            with self.lock:
                if msg["op"] == "state" and msg["samples"]:
                    newest_ns = max(s["stamp_ns"] for s in msg["samples"])
                    self.frames.append((now_s, (now_ns - newest_ns) * 1e-6))
                elif msg["op"] == "dropped":
                    self.dropped.update(msg["kinds"])

    def window(self, t0: float, t1: float) -> dict[str, Any]:
        """Frames that arrived between the monotonic times ``t0`` and ``t1``: count, rate (Hz), latency
        p50/p99 (ms), largest gap between two frames (s)."""
        with self.lock:
            got = [(t, lat) for t, lat in self.frames if t0 <= t <= t1]
        times = [t for t, _ in got]
        gaps = [b - a for a, b in itertools.pairwise(times)]
        lat = [x for _, x in got]
        return {
            "frames": len(got),
            "rate_hz": round(len(got) / max(t1 - t0, 1e-9), 2),
            "latency_p50_ms": _round(percentile(lat, 0.5)),
            "latency_p99_ms": _round(percentile(lat, 0.99)),
            "max_gap_s": _round(max(gaps, default=None), 3),
        }

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.ws.close()


def _round(x: float | None, digits: int = 1) -> float | None:
    return None if x is None else round(x, digits)


class RawClient:
    """A WebSocket client on a plain socket (module docstring): RFC 6455 handshake, masked text frames
    out, and frames in only when :meth:`read_messages` is called (which answers the pings it reads)."""

    def __init__(self, port: int, *, token: str = ADMIN_TOKEN, rcvbuf: int = 4096, path: str = "/api/v1/ws") -> None:
        """Connect to ``ws://127.0.0.1:{port}{path}`` with ``token`` as a Bearer header."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)  # before connect: fixes the window
        self.sock.settimeout(20)
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Authorization: Bearer {token}\r\n\r\n"
            ).encode()
        )
        got = b""
        while b"\r\n\r\n" not in got:
            chunk = self.sock.recv(4096)
            assert chunk, "the server closed during the handshake"
            got += chunk
        head, rest = got.split(b"\r\n\r\n", 1)
        self._buf = bytearray(rest)
        assert head.startswith(b"HTTP/1.1 101"), head
        self.close_code: int | None = None
        self.bytes_read = 0
        """Payload bytes of the frames read so far."""

    def send_text(self, text: str) -> None:
        """One masked text frame (blocks only when the server stops reading)."""
        self._send_frame(0x1, text.encode())

    def _send_frame(self, opcode: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        if n < 126:
            header = struct.pack("!BB", 0x80 | opcode, 0x80 | n)
        elif n < 1 << 16:
            header = struct.pack("!BBH", 0x80 | opcode, 0x80 | 126, n)
        else:
            header = struct.pack("!BBQ", 0x80 | opcode, 0x80 | 127, n)
        self.sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def read_messages(self, duration_s: float, *, limit: int = 100_000) -> list[dict[str, Any]]:
        """The text messages that arrive within ``duration_s`` (at most ``limit``); a close frame ends
        it (its code in :attr:`close_code`)."""
        out: list[dict[str, Any]] = []
        end = time.monotonic() + duration_s
        while len(out) < limit and self.close_code is None and time.monotonic() < end:
            frame = self._frame(end)
            if frame is None:
                break
            opcode, payload = frame
            if opcode == 0x1:
                out.append(json.loads(payload))
            elif opcode == 0x9:  # the server's keepalive ping: answered when read, as a browser does
                self._send_frame(0xA, payload)
            elif opcode == 0x8:
                self.close_code = struct.unpack("!H", payload[:2])[0] if len(payload) >= 2 else 1005
        return out

    def _frame(self, end: float) -> tuple[int, bytes] | None:
        """The next whole frame (opcode, payload), or None at ``end`` (a partial frame stays buffered)."""
        if not self._fill(2, end):
            return None
        opcode, n, off = self._buf[0] & 0x0F, self._buf[1] & 0x7F, 2
        if n == 126:
            if not self._fill(4, end):
                return None
            n, off = struct.unpack("!H", self._buf[2:4])[0], 4
        elif n == 127:
            if not self._fill(10, end):
                return None
            n, off = struct.unpack("!Q", self._buf[2:10])[0], 10
        if not self._fill(off + n, end):
            return None
        payload = bytes(self._buf[off : off + n])
        del self._buf[: off + n]
        self.bytes_read += n
        return opcode, payload

    def _fill(self, n: int, end: float) -> bool:
        while len(self._buf) < n:
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(n - len(self._buf))  # no more than needed: a slow reader reads slowly
            except (TimeoutError, OSError):
                return False
            if not chunk:
                return False
            self._buf += chunk
        return True

    def close(self) -> None:
        self.sock.close()
