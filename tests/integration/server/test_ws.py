"""``WS /api/v1/ws`` over a REAL uvicorn server with REAL ``websockets`` clients (DESIGN §5).

Each test starts uvicorn in a thread on a free loopback port (port 0) with a minimal FastAPI
app: the route of :mod:`server.api.routes.ws` and ``app.state.station`` holding a :class:`Hub`
and a fake auth that accepts only ``good-token``. Producers call the hub from plain threads,
as the ground station's manager thread does. Every wait is bounded in time and count.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import threading
import time
from collections.abc import Callable, Coroutine, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, TypeVar

import pytest
import uvicorn
from fastapi import FastAPI
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from server.api.routes.ws import router
from server.hub.fanout import Hub

T = TypeVar("T")
MISSIONS = {"m-1", "m-2"}
GOOD = "good-token"


class FakeAuth:
    """Accepts only ``good-token`` (as a viewer: every role may subscribe), and the one-use ticket ``good-ticket``."""

    def __init__(self) -> None:
        self.tickets = {"good-ticket"}

    def authenticate(self, token: str | None) -> SimpleNamespace | None:
        return SimpleNamespace(name="alice", role="viewer") if token == GOOD else None

    def redeem_ticket(self, ticket: str) -> SimpleNamespace | None:
        if ticket not in self.tickets:
            return None
        self.tickets.discard(ticket)
        return SimpleNamespace(name="bob", role="operator")


@dataclass
class LiveServer:
    hub: Hub
    url: str
    port: int
    loop: asyncio.AbstractEventLoop

    def on_loop(self, coro: Coroutine[Any, Any, T], timeout_s: float = 10.0) -> T:
        """Run ``coro`` on the server's event loop (where the hub's connections live)."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)


@contextmanager
def live_server(*, uvicorn_options: dict[str, Any] | None = None, **hub_kwargs: Any) -> Iterator[LiveServer]:
    """uvicorn (``uvicorn_options``: more of its ``Config``) serving a hub made with ``hub_kwargs``."""
    hub = Hub(version="test-1", mission_exists=lambda m: m in MISSIONS, **hub_kwargs)
    app = FastAPI()
    app.include_router(router)
    app.state.station = SimpleNamespace(hub=hub, auth=FakeAuth())
    config = uvicorn.Config(
        app, host="127.0.0.1", port=0, log_level="warning", lifespan="off", **(uvicorn_options or {})
    )
    server = uvicorn.Server(config)
    loops: list[asyncio.AbstractEventLoop] = []

    async def main() -> None:
        loops.append(asyncio.get_running_loop())
        await server.serve()

    thread = threading.Thread(target=asyncio.run, args=(main(),), name="uvicorn", daemon=True)
    thread.start()
    for _ in range(1000):  # ≤ 10 s
        if server.started or not thread.is_alive():
            break
        time.sleep(0.01)
    assert server.started, "uvicorn did not start"
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield LiveServer(hub=hub, url=f"ws://127.0.0.1:{port}/api/v1/ws", port=port, loop=loops[0])
    finally:
        server.should_exit = True
        thread.join(15.0)
        assert not thread.is_alive(), "uvicorn did not stop"


@pytest.fixture
def live() -> Iterator[LiveServer]:
    with live_server() as srv:
        yield srv


def run(main: Callable[[], Coroutine[Any, Any, None]], timeout_s: float = 60.0) -> None:
    asyncio.run(asyncio.wait_for(main(), timeout_s))


def open_ws(url: str, *, token: str | None = GOOD, via: str = "header", **kwargs: Any) -> Any:
    """A websockets client; the token in the Authorization header or the ``token`` query parameter."""
    if token is not None and via == "query":
        return connect(f"{url}?token={token}", max_size=4 * 2**20, **kwargs)
    headers = {"Authorization": f"Bearer {token}"} if token is not None else None
    return connect(url, additional_headers=headers, max_size=4 * 2**20, **kwargs)


def small_buffer_socket(port: int) -> socket.socket:
    """A loopback TCP socket with a fixed 64 KiB receive buffer (no autotuning, which may grow to tens of MB)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
    sock.connect(("127.0.0.1", port))
    sock.setblocking(False)
    return sock


async def recv(ws: ClientConnection, timeout_s: float = 5.0) -> dict[str, Any]:
    msg = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
    assert isinstance(msg, dict)
    return msg


async def recv_until(
    ws: ClientConnection, op: str, *, timeout_s: float = 5.0, limit: int = 10_000
) -> list[dict[str, Any]]:
    """Messages up to and including the first of ``op`` (bounded in time and count)."""
    out: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout_s
    for _ in range(limit):
        msg = await recv(ws, max(deadline - time.monotonic(), 0.01))
        out.append(msg)
        if msg["op"] == op:
            return out
    raise AssertionError(f"no {op!r} in {limit} messages")


async def handshake(ws: ClientConnection, mission_id: str = "m-1", **subscribe: Any) -> dict[str, Any]:
    """Read server_info, subscribe, return the ack."""
    info = await recv(ws)
    assert info["op"] == "server_info"
    await ws.send(json.dumps({"op": "subscribe", "mission_id": mission_id, **subscribe}))
    ack = await recv(ws)
    assert ack["op"] == "subscribed", ack
    return ack


async def closed_code(ws: ClientConnection, timeout_s: float = 5.0) -> int | None:
    """Read until the server closes the connection; its close code."""
    deadline = time.monotonic() + timeout_s
    for _ in range(10_000):
        try:
            await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.01))
        except ConnectionClosed as e:
            return e.rcvd.code if e.rcvd is not None else None
    raise AssertionError("connection not closed")


def sample(uav_id: str, seq: int) -> dict[str, Any]:
    return {
        "uav_id": uav_id,
        "seq": seq,
        "t_s": seq * 0.01,
        "x_m": 300.0,
        "y_m": float(seq),
        "heading_rad": 0.5,
        "airspeed_mps": 20.0,
    }


def test_server_info_first_then_subscribe_ack(live: LiveServer) -> None:
    async def main() -> None:
        for via in ("header", "query"):
            async with open_ws(live.url, via=via) as ws:
                info = await recv(ws)
                assert abs(info["server_time_ns"] - time.time_ns()) < 60e9
                assert info == {
                    "op": "server_info",
                    "version": "test-1",
                    "capabilities": {
                        "channels": ["state", "events", "metrics"],
                        "max_rate_hz": 10.0,
                        "queue_size": 256,
                        "max_message_bytes": 65536,
                        "station": True,
                    },
                    "role": "viewer",
                    "session_id": live.hub.session_id,
                    "server_time_ns": info["server_time_ns"],
                }
                await ws.send(
                    json.dumps({"op": "subscribe", "mission_id": "m-1", "channels": ["state"], "max_rate_hz": 4})
                )
                assert await recv(ws) == {
                    "op": "subscribed",
                    "mission_id": "m-1",
                    "channels": ["state"],
                    "max_rate_hz": 4.0,
                }
                await ws.send('{"op":"ping"}')
                pong = await recv(ws)
                assert pong["server_time_ns"] >= info["server_time_ns"]
                assert pong == {
                    "op": "pong",
                    "session_id": live.hub.session_id,
                    "server_time_ns": pong["server_time_ns"],
                }

    run(main)


def test_state_frames_coalesced_and_at_most_the_rate(live: LiveServer) -> None:
    """3 UAVs published at 100 Hz for 2 s from a thread; clients at 5 Hz and at 50 Hz (clamped to 10)."""
    publish_s, publish_hz = 2.0, 100.0
    n_pub = int(publish_s * publish_hz)

    def produce() -> None:
        for seq in range(n_pub):
            live.hub.publish_states("m-1", [sample(u, seq) for u in ("uav-2", "uav-1", "uav-3")])
            time.sleep(1.0 / publish_hz)

    async def collect(ws: ClientConnection, stop: asyncio.Event) -> list[tuple[float, dict[str, Any]]]:
        frames: list[tuple[float, dict[str, Any]]] = []
        for _ in range(10_000):
            if stop.is_set():
                break
            try:
                msg = await recv(ws, 0.05)
            except TimeoutError:
                continue
            assert msg["op"] == "state"
            frames.append((time.monotonic(), msg))
        return frames

    async def main() -> None:
        async with open_ws(live.url) as slow, open_ws(live.url) as fast:
            assert (await handshake(slow, channels=["state"], max_rate_hz=5))["max_rate_hz"] == 5.0
            assert (await handshake(fast, channels=["state"], max_rate_hz=50))["max_rate_hz"] == 10.0
            stop = asyncio.Event()
            tasks = [asyncio.create_task(collect(ws, stop)) for ws in (slow, fast)]
            t0 = time.monotonic()
            await asyncio.to_thread(produce)
            await asyncio.sleep(0.5)  # the last frame is flushed within one period
            stop.set()
            duration_s = time.monotonic() - t0
            results = await asyncio.gather(*tasks)
        for rate, frames in zip((5.0, 10.0), results, strict=True):
            assert len(frames) <= rate * duration_s + 1, (rate, len(frames), duration_s)
            assert len(frames) >= rate * publish_s * 0.5, (rate, len(frames))
            # never a burst: the server flushes at most once per period, so any 1 s of arrivals holds at
            # most rate + 1 frames, + 1 more for scheduling jitter on a loaded machine
            times = [t for t, _ in frames]
            densest = max(sum(1 for u in times if t <= u < t + 1.0) for t in times)
            assert densest <= rate + 2, (rate, densest)
            seqs = []
            for _, frame in frames:
                assert frame["mission_id"] == "m-1"
                assert [s["uav_id"] for s in frame["samples"]] == ["uav-1", "uav-2", "uav-3"]
                assert len({s["seq"] for s in frame["samples"]}) == 1
                seqs.append(frame["samples"][0]["seq"])
            assert seqs == sorted(set(seqs))  # strictly newer each frame
            assert seqs[-1] == n_pub - 1  # the newest sample is delivered
            assert len(seqs) < n_pub / 4  # coalesced: far fewer frames than samples

    run(main)


def test_events_all_delivered_in_order_metrics_latest(live: LiveServer) -> None:
    def produce() -> None:
        for i in range(200):
            live.hub.publish_event("m-1", {"kind": "note", "n": i})
            live.hub.publish_metrics("m-1", {"n": i})
            if i % 20 == 0:
                time.sleep(0.02)

    async def main() -> None:
        async with open_ws(live.url) as ws:
            await handshake(ws, channels=["events", "metrics"])
            await asyncio.to_thread(produce)
            events: list[int] = []
            metrics: list[int] = []
            for _ in range(1000):
                msg = await recv(ws)
                assert msg["op"] in ("event", "metrics") and msg["mission_id"] == "m-1"
                if msg["op"] == "event":
                    events.append(msg["event"]["n"])
                else:
                    metrics.append(msg["metrics"]["n"])
                if len(events) == 200 and metrics and metrics[-1] == 199:
                    break
            assert events == list(range(200))
            assert metrics == sorted(metrics) and len(metrics) < 200  # latest only, per tick

    run(main)


def test_unsubscribe_stops_frames(live: LiveServer) -> None:
    stop = threading.Event()

    def produce() -> None:
        for seq in range(2000):  # ≤ 20 s
            if stop.is_set():
                return
            live.hub.publish_states("m-1", [sample("uav-1", seq)])
            live.hub.publish_event("m-1", {"n": seq})
            time.sleep(0.01)

    async def main() -> None:
        producer = threading.Thread(target=produce)
        producer.start()
        try:
            async with open_ws(live.url) as ws:
                await handshake(ws, channels=["state", "events"])
                got = await recv_until(ws, "state")
                assert got[-1]["op"] == "state"
                await ws.send(json.dumps({"op": "unsubscribe", "mission_id": "m-1"}))
                await ws.send(json.dumps({"op": "ping"}))
                await recv_until(ws, "pong")
                with pytest.raises(TimeoutError):  # nothing more for 0.6 s (6 ticks) while publishing goes on
                    await recv(ws, 0.6)
                assert live.hub.subscribers("m-1") == 0
        finally:
            stop.set()
            producer.join(5.0)

    run(main)


def test_garbage_gets_errors_and_the_connection_stays_usable(live: LiveServer) -> None:
    cases: list[tuple[str | bytes, str]] = [
        ("this is not json", "message is not valid JSON"),
        (b"\x00\x01binary", "binary frames are not accepted: send JSON text"),
        ("[1, 2, 3]", "message must be a JSON object, got an array"),
        (
            '{"op": "launch"}',
            "unknown op 'launch' (expected one of ping, subscribe, subscribe_station, unsubscribe, "
            "unsubscribe_station)",
        ),
        ('{"op": "subscribe", "mission_id": "../etc"}', "mission id '../etc'"),
        ('{"op": "subscribe", "mission_id": "m-1", "max_rate_hz": NaN}', "max_rate_hz must be a finite number > 0"),
        ('{"op": "subscribe", "mission_id": "m-1", "channels": ["video"]}', "unknown channel 'video'"),
        ('{"op": "subscribe", "mission_id": "m-9"}', "no mission 'm-9'"),
    ]

    async def main() -> None:
        async with open_ws(live.url) as ws:
            assert (await recv(ws))["op"] == "server_info"
            for payload, detail in cases:
                await ws.send(payload)
                msg = await recv(ws)
                assert msg["op"] == "error" and detail in msg["detail"], (payload, msg)
            await ws.send(json.dumps({"op": "subscribe", "mission_id": "m-2", "channels": ["events"]}))
            assert (await recv(ws))["op"] == "subscribed"
            live.hub.publish_event("m-2", {"kind": "still-here"})
            assert (await recv(ws))["event"] == {"kind": "still-here"}
        assert live.hub.stats()["errors_sent"] == len(cases)

    run(main)


@pytest.mark.parametrize(("abuse", "code"), [("oversize", 1009), ("flood", 1008)])
def test_abuse_closes_only_that_client(abuse: str, code: int) -> None:
    with live_server(flood_messages_per_s=20) as live:

        async def main() -> None:
            async with open_ws(live.url) as bad, open_ws(live.url) as good:
                await handshake(good, channels=["events"])
                assert (await recv(bad))["op"] == "server_info"
                if abuse == "oversize":
                    await bad.send(json.dumps({"op": "ping", "pad": "x" * 70_000}))
                else:
                    for _ in range(40):
                        await bad.send('{"op":"ping"}')
                assert await closed_code(bad) == code
                live.hub.publish_event("m-1", {"n": 1})
                assert (await recv(good))["event"] == {"n": 1}
                await good.send('{"op":"ping"}')
                assert (await recv(good))["op"] == "pong"
            stats = live.hub.stats()
            assert (stats["closed_too_big"], stats["closed_flood"]) == ((1, 0) if abuse == "oversize" else (0, 1))

        run(main)


def test_client_that_never_reads_is_bounded_and_told_what_it_missed() -> None:
    """60 KB events into a client that stops reading: buffers fill, its hub queue (16) drops the oldest.

    The stuck client's socket has a fixed small receive buffer, its library queue holds 4
    messages and permessage-deflate is off, so ~24 MB of events cannot all be in flight
    whatever the kernel's autotuning.

    The reading client gets all 400 events; the stuck one, once it reads again, gets a ``dropped``
    notice whose counts plus the events it did get add up to exactly 400, newest last.
    """
    n_events, pad = 400, os.urandom(30_000).hex()  # 60 KB, incompressible (and compression is off)
    with live_server(queue_size=16) as live:

        async def main() -> None:
            stuck_sock = small_buffer_socket(live.port)
            async with (
                open_ws(live.url, sock=stuck_sock, max_queue=4, compression=None) as stuck,
                open_ws(live.url, compression=None) as reader,
            ):
                await handshake(stuck, channels=["events"])
                await handshake(reader, channels=["events"])
                got: list[int] = []
                batch = 16  # ≤ queue_size, so the reading client (one tick per batch) never drops
                for start in range(0, n_events, batch):
                    for n in range(start, start + batch):
                        live.hub.publish_event("m-1", {"n": n, "pad": pad})
                    for _ in range(batch):
                        got.append((await recv(reader))["event"]["n"])
                assert got == list(range(n_events))
                await asyncio.sleep(0.3)
                dropped = live.hub.stats()["dropped"]
                assert dropped > 0  # the stuck client's buffers filled up: drops, not blocking
                events: list[int] = []
                notices: list[int] = []
                for _ in range(2 * n_events):
                    msg = await recv(stuck)
                    if msg["op"] == "dropped":
                        notices.append(msg["count"])
                    else:
                        events.append(msg["event"]["n"])
                    if events and events[-1] == n_events - 1:
                        break
                assert sum(notices) == dropped
                assert len(events) + dropped == n_events
                assert events == sorted(events) and events[-1] == n_events - 1

        run(main)


@pytest.mark.parametrize(("token", "detail"), [(None, "missing token"), ("bad-token", "invalid token")])
def test_unauthenticated_gets_error_and_4401(live: LiveServer, token: str | None, detail: str) -> None:
    async def main() -> None:
        async with open_ws(live.url, token=token) as ws:
            msg = await recv(ws)
            assert msg["op"] == "error" and msg["detail"].startswith(detail)
            assert await closed_code(ws) == 4401
        assert live.hub.stats()["clients"] == 0

    run(main)


def test_shutdown_closes_clients_with_1001(live: LiveServer) -> None:
    async def main() -> None:
        async with open_ws(live.url) as a, open_ws(live.url) as b:
            await handshake(a)
            await handshake(b, mission_id="m-2")
            assert live.hub.stats()["clients"] == 2
            await asyncio.to_thread(live.on_loop, live.hub.close())
            assert await closed_code(a) == 1001
            assert await closed_code(b) == 1001
        assert live.hub.stats()["clients"] == 0
        async with open_ws(live.url) as late:  # after close the hub refuses new connections
            assert await closed_code(late) == 1001

    run(main)


def test_browser_logins_subprotocol_and_one_use_ticket(live: LiveServer) -> None:
    """Issue 14: ``skyring.v1, bearer.<token>`` logs in and only ``skyring.v1`` is echoed; a ticket works
    once; ``bearer.`` without ``skyring.v1``, a bad subprotocol token or a used ticket gets 4401."""

    async def main() -> None:
        async with connect(live.url, subprotocols=["skyring.v1", f"bearer.{GOOD}"]) as ws:  # type: ignore[list-item]
            assert ws.subprotocol == "skyring.v1"
            assert ws.response is not None and ws.response.headers["Sec-WebSocket-Protocol"] == "skyring.v1"
            info = await recv(ws)
            assert info["op"] == "server_info" and info["role"] == "viewer"
            assert isinstance(info["session_id"], str) and info["session_id"] == live.hub.session_id
            assert abs(info["server_time_ns"] - time.time_ns()) < 60e9
        async with connect(f"{live.url}?ticket=good-ticket") as ws:
            info = await recv(ws)
            assert info["op"] == "server_info" and info["role"] == "operator"
        cases = [
            ({"uri": f"{live.url}?ticket=good-ticket"}, "invalid ticket: unknown, used or expired"),
            ({"uri": live.url, "subprotocols": ["skyring.v1", "bearer.nope"]}, "invalid token"),
            ({"uri": live.url, "subprotocols": [f"bearer.{GOOD}"]}, "offer the 'skyring.v1' subprotocol"),
        ]
        for kwargs, detail in cases:
            async with connect(**kwargs) as ws:  # type: ignore[arg-type]
                first = await recv(ws)
                assert first["op"] == "error" and first["detail"].startswith(detail), first
                assert await closed_code(ws) == 4401

    run(main)
