"""The WebSocket hub (DESIGN §5): wire format, coalescing and rate on a fake clock, drops, limits, lifecycle.

Connection-level tests drive :meth:`Hub.serve` with an in-process fake socket (the hub's one I/O
seam); the same behaviour over a real uvicorn server is in tests/integration/server/test_ws.py.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import threading
from collections.abc import Callable, Coroutine
from typing import Any

import pytest

from server.api.routes.ws import bearer_token
from server.clock import ManualClock
from server.hub import messages as wm
from server.hub.buffers import OutQueue, Subscription
from server.hub.fanout import Hub

# -- wire format ------------------------------------------------------------------------------


def test_parse_subscribe_full_and_defaults() -> None:
    msg = wm.parse_client_message(
        '{"op":"subscribe","mission_id":"m-1","channels":["events","state","events"],"max_rate_hz":5}'
    )
    assert msg == wm.Subscribe("m-1", ("state", "events"), 5.0)
    assert wm.parse_client_message('{"op":"subscribe","mission_id":"m-1"}') == wm.Subscribe("m-1", wm.CHANNELS, None)
    assert wm.parse_client_message('{"op":"unsubscribe","mission_id":"m-1"}') == wm.Unsubscribe("m-1")
    assert wm.parse_client_message('{"op":"ping"}') == wm.Ping()


@pytest.mark.parametrize(
    ("text", "detail"),
    [
        ("not json", "message is not valid JSON"),
        ("[1, 2]", "message must be a JSON object, got an array"),
        ('"subscribe"', "message must be a JSON object, got a string"),
        ('{"mission_id":"m-1"}', "message needs an 'op' string"),
        ('{"op":7}', "message needs an 'op' string"),
        (
            '{"op":"launch"}',
            "unknown op 'launch' (expected one of ping, subscribe, subscribe_station, unsubscribe, "
            "unsubscribe_station)",
        ),
        ('{"op":"ping","x":1}', "unknown field 'x' for op 'ping'"),
        ('{"op":"subscribe","mission_id":"m-1","chanels":["state"]}', "unknown field 'chanels' for op 'subscribe'"),
        ('{"op":"subscribe"}', "mission_id must be a string, got nothing"),
        ('{"op":"subscribe","mission_id":12}', "mission_id must be a string, got a number"),
        ('{"op":"subscribe","mission_id":"M 1"}', "mission id 'M 1'"),
        ('{"op":"unsubscribe","mission_id":"' + "a" * 5000 + '"}', "mission id is 5000 characters long"),
        ('{"op":"subscribe","mission_id":"m-1","channels":[]}', "channels must be a non-empty array"),
        ('{"op":"subscribe","mission_id":"m-1","channels":"state"}', "channels must be a non-empty array"),
        ('{"op":"subscribe","mission_id":"m-1","channels":["video"]}', "unknown channel 'video'"),
        ('{"op":"subscribe","mission_id":"m-1","channels":[1]}', "unknown channel a number"),
        ('{"op":"subscribe","mission_id":"m-1","max_rate_hz":NaN}', "max_rate_hz must be a finite number > 0, got nan"),
        ('{"op":"subscribe","mission_id":"m-1","max_rate_hz":Infinity}', "finite number > 0, got inf"),
        ('{"op":"subscribe","mission_id":"m-1","max_rate_hz":0}', "finite number > 0, got 0.0"),
        ('{"op":"subscribe","mission_id":"m-1","max_rate_hz":-3}', "finite number > 0, got -3.0"),
        ('{"op":"subscribe","mission_id":"m-1","max_rate_hz":"10"}', "max_rate_hz must be a number, got a string"),
        ('{"op":"subscribe","mission_id":"m-1","max_rate_hz":true}', "max_rate_hz must be a number, got a boolean"),
        ("[" * 100_000 + "]" * 100_000, "message is not valid JSON"),
    ],
)
def test_parse_refuses_with_the_reason(text: str, detail: str) -> None:
    with pytest.raises(wm.ProtocolError) as e:
        wm.parse_client_message(text)
    assert detail in str(e.value)
    assert len(str(e.value)) < 300  # never echoes a huge client string


def test_encode_is_standard_json() -> None:
    text = wm.encode({"op": "state", "samples": [{"x_m": float("nan"), "y_m": float("inf"), "t_s": 1.5}]})
    assert json.loads(text) == {"op": "state", "samples": [{"x_m": None, "y_m": None, "t_s": 1.5}]}
    assert "NaN" not in text and "Infinity" not in text


def test_server_info_shape() -> None:
    info = wm.server_info(
        "1.2.3",
        max_rate_hz=10.0,
        queue_size=256,
        max_message_bytes=65536,
        role="operator",
        session_id="s-1",
        server_time_ns=1_765_700_000_000_000_000,
    )
    assert info == {
        "op": "server_info",
        "version": "1.2.3",
        "capabilities": {
            "channels": ["state", "events", "metrics"],
            "max_rate_hz": 10.0,
            "queue_size": 256,
            "max_message_bytes": 65536,
            "station": True,
        },
        "role": "operator",
        "session_id": "s-1",
        "server_time_ns": 1_765_700_000_000_000_000,
    }


@pytest.mark.parametrize(
    ("header", "query", "expected"),
    [
        ("Bearer abc", None, "abc"),
        ("bearer   abc ", "q", "abc"),
        ("Basic abc", "q", "q"),
        ("Bearer ", None, None),
        (None, "q", "q"),
        (None, "", None),
        (None, None, None),
    ],
)
def test_bearer_token(header: str | None, query: str | None, expected: str | None) -> None:
    assert bearer_token(header, query) == expected


# -- coalescing and rate on a fake clock ------------------------------------------------------


def _sample(uav_id: str, seq: int, t_s: float) -> dict[str, Any]:
    return {
        "uav_id": uav_id,
        "seq": seq,
        "t_s": t_s,
        "x_m": 1.0 * seq,
        "y_m": 0.0,
        "heading_rad": 0.0,
        "airspeed_mps": 20.0,
    }


def test_state_frames_coalesce_newest_per_uav_at_most_rate() -> None:
    """100 Hz of samples from 3 UAVs for 2 s, ticked every 1 ms: ≤ 10 frames/s, each the newest per UAV."""
    clock = ManualClock(monotonic_s=0.0)
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames: list[tuple[float, dict[str, Any]]] = []
    last: dict[str, int] = {}
    for ms in range(2000):
        now = clock.monotonic_s()
        if ms % 10 == 0:  # 100 Hz producer
            seq = ms // 10
            batch = [_sample(u, seq, now) for u in ("u-c", "u-a", "u-b")]
            sub.offer_states(((s["uav_id"], s) for s in batch), now_s=now)
            last = dict.fromkeys(("u-a", "u-b", "u-c"), seq)
        frames.extend((now, m) for m in sub.flush(now))
        clock.advance(0.001)
    duration_s = 2.0
    assert 10.0 * duration_s - 1 <= len(frames) <= 10.0 * duration_s + 1
    times = [t for t, _ in frames]
    assert min(b - a for a, b in itertools.pairwise(times)) >= 0.1 - 1e-9
    for _, frame in frames:
        assert frame["op"] == "state"
        assert [s["uav_id"] for s in frame["samples"]] == ["u-a", "u-b", "u-c"]  # one per UAV, sorted
    # each frame carries the newest sample offered before it: the last frame has the last seq seen by then
    seqs = [frame["samples"][0]["seq"] for _, frame in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert frames[1][1]["samples"][0]["seq"] == 10  # at t = 0.1 s the 11th sample (t = 0.10 s) is newest
    assert seqs[-1] <= last["u-a"]


def test_events_all_in_order_metrics_latest_only() -> None:
    sub = Subscription("m-1", ["events", "metrics"], max_rate_hz=2.0, max_events=100, now_s=0.0)
    assert sub.flush(0.0) == []  # due, nothing pending
    delivered: list[int] = []
    metrics_seen: list[int] = []
    t = 0.0
    for i in range(50):
        sub.offer_event({"kind": "k", "n": i})
        sub.offer_metrics({"n": i})
        sub.offer_states([("u-1", _sample("u-1", i, t))], now_s=t)  # not subscribed: ignored
        for m in sub.flush(t):
            assert m["op"] in ("event", "metrics")
            if m["op"] == "event":
                delivered.append(m["event"]["n"])
            else:
                metrics_seen.append(m["metrics"]["n"])
        t += 0.05
    for m in sub.flush(t + 1.0):
        if m["op"] == "event":
            delivered.append(m["event"]["n"])
        else:
            metrics_seen.append(m["metrics"]["n"])
    assert delivered == list(range(50))
    assert metrics_seen[-1] == 49 and len(metrics_seen) <= 2.0 * t + 2  # one per flush at most
    assert sub.take_unreported_drops() == 0


def test_held_events_are_bounded_and_drops_counted() -> None:
    sub = Subscription("m-1", ["events"], max_rate_hz=10.0, max_events=5, now_s=0.0)
    dropped = sum(sub.offer_event({"n": i}) for i in range(12))
    assert dropped == 7 and sub.take_unreported_drops() == 7 and sub.take_unreported_drops() == 0
    assert [m["event"]["n"] for m in sub.flush(0.0)] == [7, 8, 9, 10, 11]


def test_resubscribe_changes_channels_and_rate() -> None:
    sub = Subscription("m-1", ["state", "events"], max_rate_hz=10.0, max_events=5, now_s=0.0)
    sub.offer_event({"n": 1})
    sub.update(["state"], max_rate_hz=1.0)
    sub.offer_event({"n": 2})
    sub.offer_states([("u-1", _sample("u-1", 0, 0.0))], now_s=0.0)
    assert [m["op"] for m in sub.flush(0.0)] == ["state"]
    sub.offer_states([("u-1", _sample("u-1", 1, 0.5))], now_s=0.5)
    assert sub.flush(0.5) == [] and sub.flush(0.999) == []  # period now 1 s
    # the round of t = 0.5 s is half a period old at 1.0 s and the next one is expected then (samples
    # every 0.5 s): the frame waits for it, half a period at most, and none comes
    assert sub.wake_s() == pytest.approx(1.5)
    assert [m["samples"][0]["seq"] for m in sub.flush(1.5)] == [1]


def test_out_queue_drops_oldest_and_reports_once() -> None:
    q = OutQueue(3, control_size=2)
    assert sum(q.put_data("event", "m-1", f"d{i}") for i in range(5)) == 2
    assert q.put_control("pong", "c0") == 0
    q.add_drops(4)
    assert q.pop() == (
        "dropped",
        '{"op":"dropped","count":6,"kinds":{"event":6},"missions":{"m-1":{"event":2}}}',
    )
    assert [q.pop() for _ in range(4)] == [("pong", "c0"), ("event", "d2"), ("event", "d3"), ("event", "d4")]
    assert q.pop() is None
    q.put_data("state", "m-1", "a")
    q.put_data("state", "m-2", "b")
    q.put_data("state", "m-1", "c")
    assert q.purge("m-1") == 2 and len(q) == 1 and q.pop() == ("state", "b")


def test_hub_limits_validated() -> None:
    for kwargs in (
        {"max_rate_hz": 0.0},
        {"max_rate_hz": 11.0},
        {"max_rate_hz": float("nan")},
        {"queue_size": 0},
        {"max_message_bytes": 0},
        {"flood_messages_per_s": 0},
    ):
        with pytest.raises(ValueError):
            Hub(version="t", **kwargs)


def test_publish_validates_samples_even_without_subscribers() -> None:
    hub = Hub(version="t")
    with pytest.raises(ValueError, match="uav_id"):
        hub.publish_states("m-1", [{"seq": 1}])
    hub.publish_states("m-1", [_sample("u-1", 0, 0.0)])  # nobody subscribed: nothing happens
    assert hub.stats() == {
        "clients": 0,
        "messages_sent": 0,
        "dropped": 0,
        "events_dropped": 0,
        "replies_dropped": 0,
        "closed_flood": 0,
        "closed_too_big": 0,
        "errors_sent": 0,
    }


# -- connections over a fake socket -----------------------------------------------------------


class FakeSocket:
    """An accepted connection: the test feeds ASGI messages in and reads sent texts out."""

    def __init__(self, *, open_gate: bool = True) -> None:
        self.incoming: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self.sent: list[dict[str, Any]] = []
        self.gate = asyncio.Event()
        if open_gate:
            self.gate.set()
        self.closed: tuple[int, str | None] | None = None
        self.fail_sends = False

    async def receive(self) -> dict[str, Any]:
        return await self.incoming.get()

    async def send_text(self, data: str) -> None:
        await self.gate.wait()
        if self.fail_sends:
            raise OSError("connection reset")
        self.sent.append(json.loads(data))

    async def close(self, code: int = 1000, reason: str | None = None) -> None:
        self.closed = (code, reason)

    def send(self, message: dict[str, Any] | str) -> None:
        text = message if isinstance(message, str) else json.dumps(message)
        self.incoming.put_nowait({"type": "websocket.receive", "text": text})

    def ops(self) -> list[str]:
        return [m["op"] for m in self.sent]


async def _until(predicate: Callable[[], bool], *, timeout_s: float = 3.0) -> None:
    """Poll ``predicate`` every 5 ms, at most ``timeout_s``; fail the test if it never holds."""
    for _ in range(int(timeout_s / 0.005)):
        if predicate():
            return
        await asyncio.sleep(0.005)
    raise AssertionError("condition not reached in time")


async def _until_count(sock: FakeSocket, op: str, n: int) -> None:
    """Wait (bounded) until ``sock`` has been sent ``n`` messages of ``op``."""
    await _until(lambda: sock.ops().count(op) == n)


def _run(test: Callable[[], Coroutine[Any, Any, None]]) -> None:
    asyncio.run(asyncio.wait_for(test(), 20.0))


async def _connect(hub: Hub, sock: FakeSocket) -> asyncio.Task[None]:
    task = asyncio.create_task(hub.serve(sock, "tester"))
    await _until(lambda: hub.stats()["clients"] == 1 or task.done())
    return task


def test_serve_info_ack_state_event_metrics() -> None:
    async def main() -> None:
        hub = Hub(version="9.9", mission_exists=lambda m: m == "m-1")
        sock = FakeSocket()
        task = await _connect(hub, sock)
        await _until(lambda: len(sock.sent) == 1)
        assert sock.sent[0]["op"] == "server_info" and sock.sent[0]["version"] == "9.9"
        sock.send(
            {"op": "subscribe", "mission_id": "m-1", "channels": ["state", "events", "metrics"], "max_rate_hz": 50}
        )
        await _until(lambda: "subscribed" in sock.ops())
        assert sock.sent[1] == {
            "op": "subscribed",
            "mission_id": "m-1",
            "channels": ["state", "events", "metrics"],
            "max_rate_hz": 10.0,  # 50 asked, clamped to the hub's maximum
        }
        hub.publish_states("m-1", [_sample("u-1", 1, 0.1), _sample("u-2", 1, 0.1)])
        hub.publish_states("m-1", [_sample("u-1", 2, 0.2)])
        hub.publish_event("m-1", {"kind": "started"})
        hub.publish_metrics("m-1", {"spacing_error_rad": 0.1})
        hub.publish_states("m-2", [_sample("u-9", 1, 0.1)])  # another mission: not for us
        await _until(lambda: {"state", "event", "metrics"} <= set(sock.ops()))
        state = next(m for m in sock.sent if m["op"] == "state")
        assert state["mission_id"] == "m-1"
        assert [(s["uav_id"], s["seq"]) for s in state["samples"]] == [("u-1", 2), ("u-2", 1)]
        assert next(m for m in sock.sent if m["op"] == "event") == {
            "op": "event",
            "mission_id": "m-1",
            "event": {"kind": "started"},
        }
        sock.incoming.put_nowait({"type": "websocket.disconnect", "code": 1000})
        await asyncio.wait_for(task, 3.0)
        assert sock.closed is None  # the peer closed; nothing to close
        assert hub.stats()["clients"] == 0 and hub.subscribers("m-1") == 0

    _run(main)


def test_bad_messages_get_errors_and_the_connection_stays() -> None:
    async def main() -> None:
        hub = Hub(version="t", mission_exists=lambda m: m == "m-1")
        sock = FakeSocket()
        task = await _connect(hub, sock)
        sock.send("{oops")
        sock.incoming.put_nowait({"type": "websocket.receive", "bytes": b"\x00\x01"})
        sock.send({"op": "subscribe", "mission_id": "m-404"})
        sock.send({"op": "unsubscribe", "mission_id": "m-1"})
        sock.send('{"op":"subscribe","mission_id":"m-1","max_rate_hz":NaN}')
        sock.send({"op": "ping"})
        await _until(lambda: "pong" in sock.ops())
        assert [m.get("detail") for m in sock.sent if m["op"] == "error"] == [
            "message is not valid JSON",
            "binary frames are not accepted: send JSON text",
            "no mission 'm-404'",
            "not subscribed to mission 'm-1'",
            "max_rate_hz must be a finite number > 0, got nan",
        ]
        assert hub.stats()["errors_sent"] == 5 and not task.done() and sock.closed is None
        sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["events"]})
        await _until(lambda: "subscribed" in sock.ops())
        await hub.close()
        assert sock.closed is not None and sock.closed[0] == 1001
        assert task.done()

    _run(main)


def test_mission_lookup_failure_is_an_error_not_a_crash() -> None:
    def broken(mission_id: str) -> bool:
        raise LookupError("db down")

    async def main() -> None:
        hub = Hub(version="t", mission_exists=broken)
        sock = FakeSocket()
        task = await _connect(hub, sock)
        sock.send({"op": "subscribe", "mission_id": "m-1"})
        await _until(lambda: "error" in sock.ops())
        assert sock.sent[-1]["detail"] == "could not look up mission 'm-1', try again" and not task.done()
        await hub.close()

    _run(main)


def test_unsubscribe_purges_queued_frames_and_stops() -> None:
    async def main() -> None:
        hub = Hub(version="t")
        sock = FakeSocket()
        task = await _connect(hub, sock)
        sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["events"]})
        await _until(lambda: "subscribed" in sock.ops())
        sock.gate.clear()  # hold sends so frames queue up
        hub.publish_events("m-1", [{"n": i} for i in range(20)])
        await asyncio.sleep(0.3)  # ≥ 2 ticks at 10 Hz: the events are in the client's queue
        sock.send({"op": "unsubscribe", "mission_id": "m-1"})
        sock.send({"op": "ping"})
        await _until(lambda: hub.subscribers("m-1") == 0)
        hub.publish_events("m-1", [{"n": 99}])
        sock.gate.set()
        await _until(lambda: "pong" in sock.ops())
        await asyncio.sleep(0.3)
        events = [m for m in sock.sent if m["op"] == "event"]
        assert len(events) <= 1  # at most the one already being written when we unsubscribed
        assert sock.ops()[-1] == "pong"
        await hub.close()
        assert task.done()

    _run(main)


def test_slow_client_queue_bounded_and_told_exact_drop_count() -> None:
    """queue_size 8, 20 events in 5 batches while one socket is stuck: it is told 12 dropped, gets the newest 8."""

    async def main() -> None:
        hub = Hub(version="t", queue_size=8)
        fast = FakeSocket()
        slow = FakeSocket(open_gate=False)  # stuck writing server_info
        fast_task = asyncio.create_task(hub.serve(fast, "fast"))
        slow_task = asyncio.create_task(hub.serve(slow, "slow"))
        for sock in (fast, slow):
            sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["events"]})
        await _until(lambda: hub.subscribers("m-1") == 2)
        for batch in range(5):
            for i in range(4):
                hub.publish_event("m-1", {"n": 4 * batch + i})
            await _until_count(fast, "event", 4 * (batch + 1))
            await asyncio.sleep(0.15)  # > one tick: the slow client's held events move to its queue
        assert hub.stats()["dropped"] == 12
        assert [m["event"]["n"] for m in fast.sent if m["op"] == "event"] == list(range(20))
        slow.gate.set()
        await _until(lambda: sum(m["op"] == "event" for m in slow.sent) == 8)
        await asyncio.sleep(0.2)
        ops = slow.ops()
        assert ops[0] == "server_info"
        assert [m["count"] for m in slow.sent if m["op"] == "dropped"] == [12]
        assert ops.index("dropped") < ops.index("event")
        assert [m["event"]["n"] for m in slow.sent if m["op"] == "event"] == list(range(12, 20))
        await hub.close()
        assert fast_task.done() and slow_task.done()

    _run(main)


def test_held_events_overflow_before_a_tick_is_reported() -> None:
    """100 events at once (faster than one tick) with queue_size 8: each client is told 92 dropped."""

    async def main() -> None:
        hub = Hub(version="t", queue_size=8)
        sock = FakeSocket()
        task = await _connect(hub, sock)
        sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["events"]})
        await _until(lambda: "subscribed" in sock.ops())
        hub.publish_events("m-1", [{"n": i} for i in range(100)])
        await _until(lambda: sum(op == "event" for op in sock.ops()) == 8)
        assert [m["count"] for m in sock.sent if m["op"] == "dropped"] == [92]
        assert [m["event"]["n"] for m in sock.sent if m["op"] == "event"] == list(range(92, 100))
        assert hub.stats()["dropped"] == 92
        await hub.close()
        assert task.done()

    _run(main)


def test_stuck_client_never_blocks_producers_or_others() -> None:
    """State frames into a socket that never drains: the queue stays bounded and every drop is reported."""

    async def main() -> None:
        hub = Hub(version="t", queue_size=4)
        stuck = FakeSocket(open_gate=False)
        other = FakeSocket()
        stuck_task = asyncio.create_task(hub.serve(stuck, "stuck"))
        other_task = asyncio.create_task(hub.serve(other, "other"))
        for sock in (stuck, other):
            sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["state"]})
        await _until(lambda: hub.subscribers("m-1") == 2)

        def produce() -> None:  # the manager thread: 100 Hz for 1.2 s
            for seq in range(120):
                hub.publish_states("m-1", [_sample("u-1", seq, seq * 0.01)])
                threading.Event().wait(0.01)

        producer = threading.Thread(target=produce)
        producer.start()
        await asyncio.to_thread(producer.join, 10.0)
        assert not producer.is_alive()
        await asyncio.sleep(0.3)  # the last samples are flushed
        other_frames = sum(op == "state" for op in other.ops())
        assert other_frames >= 8  # ≈ 12 frames in 1.2 s at 10 Hz, the other client kept receiving
        dropped = hub.stats()["dropped"]
        assert dropped >= other_frames - 4 - 2  # the stuck client held at most 4 (+ timing slack)
        stuck.gate.set()
        await _until(lambda: "state" in stuck.ops())
        await asyncio.sleep(0.3)
        states = [m for m in stuck.sent if m["op"] == "state"]
        assert len(states) <= 4 + 1
        assert sum(m["count"] for m in stuck.sent if m["op"] == "dropped") == dropped
        assert states[-1]["samples"][0]["seq"] == 119  # the newest survives
        await hub.close()
        assert stuck_task.done() and other_task.done()

    _run(main)


@pytest.mark.parametrize(("kind", "code"), [("flood", 1008), ("too_big", 1009)])
def test_abuse_closes_only_that_client(kind: str, code: int) -> None:
    async def main() -> None:
        hub = Hub(version="t", flood_messages_per_s=20, max_message_bytes=1024)
        bad, good = FakeSocket(), FakeSocket()
        bad_task = asyncio.create_task(hub.serve(bad, "bad"))
        good_task = asyncio.create_task(hub.serve(good, "good"))
        good.send({"op": "subscribe", "mission_id": "m-1", "channels": ["events"]})
        await _until(lambda: hub.subscribers("m-1") == 1)
        if kind == "flood":
            for _ in range(25):
                bad.send({"op": "ping"})
        else:
            bad.send({"op": "ping", "pad": "x" * 2000})
        await asyncio.wait_for(bad_task, 3.0)
        assert bad.closed is not None and bad.closed[0] == code
        if kind == "flood":
            assert bad.ops().count("pong") <= 20
        hub.publish_event("m-1", {"n": 1})
        await _until(lambda: "event" in good.ops())
        stats = hub.stats()
        assert (stats["closed_flood"], stats["closed_too_big"]) == ((1, 0) if kind == "flood" else (0, 1))
        assert stats["clients"] == 1 and not good_task.done()
        await hub.close()

    _run(main)


def test_a_failing_send_ends_and_cleans_up_the_client() -> None:
    async def main() -> None:
        hub = Hub(version="t")
        sock = FakeSocket()
        sock.fail_sends = True
        task = asyncio.create_task(hub.serve(sock, "x"))
        await asyncio.wait_for(task, 3.0)  # server_info fails: the connection ends, no exception escapes
        assert hub.stats()["clients"] == 0

    _run(main)


def test_serve_after_close_refuses_with_1001() -> None:
    async def main() -> None:
        hub = Hub(version="t")
        await hub.close()
        sock = FakeSocket()
        await asyncio.wait_for(hub.serve(sock, "late"), 3.0)
        assert sock.closed == (1001, "server shutting down") and sock.sent == []

    _run(main)


def test_cancelled_serve_leaks_nothing() -> None:
    async def main() -> None:
        hub = Hub(version="t")
        sock = FakeSocket()
        task = await _connect(hub, sock)
        sock.send({"op": "subscribe", "mission_id": "m-1"})
        await _until(lambda: hub.subscribers("m-1") == 1)
        before = len(asyncio.all_tasks())
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert hub.stats()["clients"] == 0 and hub.subscribers("m-1") == 0
        assert len(asyncio.all_tasks()) <= before - 5  # serve and its four tasks are gone

    _run(main)
