"""The hub's lanes and the issue-14 additions (DESIGN §5): events never pushed out by state frames,
a ``dropped`` notice that says which kinds and missions, the station channel, ``server_info`` and
``pong`` with the role, the session id and the server clock, replies dropped counted apart."""

from __future__ import annotations

import asyncio
import json

from server.clock import ManualClock
from server.hub import messages as wm
from server.hub.buffers import OutQueue
from server.hub.fanout import Hub
from tests.unit.server.hub.test_hub import FakeSocket, _connect, _run, _sample, _until


def test_state_frames_never_push_an_event_out() -> None:
    """A data lane of 2 flooded with 50 state frames around 3 events: the events all stay, in order."""
    q = OutQueue(2, event_size=3)
    drops = 0
    for i in range(50):
        drops += q.put_data("state", "m-1", f"s{i}")
        if i in (10, 20, 30):
            assert q.put_event("m-1", f"e{i}") == 0
    assert drops == 48
    notice = q.pop()
    assert notice is not None and notice[0] == "dropped"
    assert json.loads(notice[1]) == {
        "op": "dropped",
        "count": 48,
        "kinds": {"state": 48},
        "missions": {"m-1": {"state": 48}},
    }
    rest = []
    while (item := q.pop()) is not None:
        rest.append(item[1])
    assert rest == ["e10", "e20", "e30", "s48", "s49"]  # events queued before the surviving states


def test_events_and_data_leave_in_the_order_they_were_queued() -> None:
    q = OutQueue(8)
    q.put_data("state", "m-1", "s1")
    q.put_event("m-1", "e1")
    q.put_data("metrics", "m-1", "x1")
    q.put_control("pong", "p")
    q.put_event(None, "st1", op="station_event")
    assert [q.pop() for _ in range(5)] == [
        ("pong", "p"),
        ("state", "s1"),
        ("event", "e1"),
        ("metrics", "x1"),
        ("station_event", "st1"),
    ]
    assert q.pop() is None


def test_dropped_notice_by_kind_and_mission() -> None:
    q = OutQueue(1, event_size=1, control_size=1)
    q.put_data("state", "m-1", "a")
    q.put_data("state", "m-2", "b")  # drops m-1's state
    q.put_event("m-2", "c")
    q.put_event("m-2", "d")  # drops m-2's event
    q.put_control("pong", "p1")
    q.put_control("pong", "p2")  # drops a pong: no mission
    q.add_drops(3, op="event", mission_id="m-1")
    assert json.loads(q.pop()[1]) == {  # type: ignore[index]
        "op": "dropped",
        "count": 6,
        "kinds": {"event": 4, "pong": 1, "state": 1},
        "missions": {"m-1": {"event": 3, "state": 1}, "m-2": {"event": 1}},
    }
    assert q.unreported_drops == 0 and len(q) == 3
    assert q.purge("m-2") == 2 and [q.pop(), q.pop()] == [("pong", "p2"), None]


def test_server_info_and_pong_carry_role_session_and_clock() -> None:
    async def main() -> None:
        clock = ManualClock(wall_ns=1_765_700_000_000_000_000)
        hub = Hub(version="t", clock=clock, session_id="sess-1")
        sock = FakeSocket()
        task = await _connect_with_role(hub, sock, "operator")
        await _until(lambda: len(sock.sent) == 1)
        info = sock.sent[0]
        assert (info["role"], info["session_id"], info["server_time_ns"]) == (
            "operator",
            "sess-1",
            1_765_700_000_000_000_000,
        )
        assert info["capabilities"]["station"] is True
        clock.advance(2.5)
        sock.send({"op": "ping"})
        await _until(lambda: "pong" in sock.ops())
        assert sock.sent[-1] == {"op": "pong", "session_id": "sess-1", "server_time_ns": 1_765_700_002_500_000_000}
        assert Hub(version="t").session_id != Hub(version="t").session_id  # a new one per server run
        await hub.close()
        assert task.done()

    _run(main)


async def _connect_with_role(hub: Hub, sock: FakeSocket, role: str) -> asyncio.Task[None]:
    task = asyncio.create_task(hub.serve(sock, "tester", role=role))
    await _until(lambda: hub.stats()["clients"] == 1 or task.done())
    return task


def test_station_channel_delivers_lifecycle_and_fleet_events() -> None:
    async def main() -> None:
        hub = Hub(version="t")
        watcher, other = FakeSocket(), FakeSocket()
        t1 = await _connect(hub, watcher)
        t2 = asyncio.create_task(hub.serve(other, "other"))
        await _until(lambda: hub.stats()["clients"] == 2)
        hub.publish_station_events([{"type": "uav.discovered", "mission_id": None, "n": 0}])  # nobody yet
        watcher.send({"op": "subscribe_station"})
        await _until(lambda: "subscribed" in watcher.ops())
        assert watcher.sent[-1] == {"op": "subscribed", "mission_id": None, "channels": ["station"]}
        events = [
            {"type": "mission.started", "mission_id": "m-1", "n": 1},
            {"type": "uav.lost", "mission_id": None, "n": 2},
        ]
        hub.publish_station_events(events)
        await _until(lambda: watcher.ops().count("station_event") == 2)
        frames = [m for m in watcher.sent if m["op"] == "station_event"]
        assert frames == [
            {"op": "station_event", "mission_id": "m-1", "event": events[0]},
            {"op": "station_event", "mission_id": None, "event": events[1]},
        ]
        assert "station_event" not in other.ops()
        watcher.send({"op": "unsubscribe_station"})
        watcher.send({"op": "unsubscribe_station"})
        await _until(lambda: "error" in watcher.ops())
        assert watcher.sent[-1] == {"op": "error", "detail": "not subscribed to the station channel"}
        hub.publish_station_events([{"type": "uav.active", "mission_id": None, "n": 3}])
        watcher.send({"op": "ping"})
        await _until(lambda: "pong" in watcher.ops())
        assert watcher.ops().count("station_event") == 2
        await hub.close()
        assert t1.done() and t2.done()

    _run(main)


def test_a_state_flood_to_a_stuck_client_keeps_every_event() -> None:
    """queue_size 4, a stuck socket, 40 state frames and 4 events: every event arrives, and the
    notice names the state frames dropped (skyring_ws_dropped_total counts them, not events)."""

    async def main() -> None:
        hub = Hub(version="t", queue_size=4)
        sock = FakeSocket(open_gate=False)
        task = await _connect(hub, sock)
        sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["state", "events"]})
        await _until(lambda: hub.subscribers("m-1") == 1)
        for i in range(40):
            hub.publish_states("m-1", [_sample("u-1", i, i * 0.1)])
            if i % 10 == 0:
                hub.publish_event("m-1", {"n": i})
            await asyncio.sleep(0.11)  # one flush per period
        sock.gate.set()
        await _until(lambda: sock.ops().count("event") == 4)
        await asyncio.sleep(0.2)
        assert [m["event"]["n"] for m in sock.sent if m["op"] == "event"] == [0, 10, 20, 30]
        notices = [m for m in sock.sent if m["op"] == "dropped"]
        assert notices and all(set(n["kinds"]) == {"state"} for n in notices)
        stats = hub.stats()
        assert stats["events_dropped"] == 0 and stats["dropped"] == sum(n["count"] for n in notices) > 0
        await hub.close()
        assert task.done()

    _run(main)


def test_pongs_dropped_for_a_client_that_does_not_read_are_counted_apart() -> None:
    async def main() -> None:
        hub = Hub(version="t", flood_messages_per_s=45)
        sock = FakeSocket(open_gate=False)
        task = await _connect(hub, sock)
        for _ in range(40):  # under the flood limit, more than the control lane holds (32 + server_info)
            sock.send({"op": "ping"})
        # server_info is taken by the sender (stuck writing it): 32 pongs fit the control lane
        await _until(lambda: hub.stats()["replies_dropped"] == 40 - 32)
        assert hub.stats()["dropped"] == 0
        sock.gate.set()
        await _until(lambda: sock.ops().count("pong") == 32)
        assert sock.ops()[:2] == ["server_info", "dropped"]
        assert sock.sent[1] == wm.dropped_notice({("pong", None): 8})
        await hub.close()
        assert task.done()

    _run(main)
