"""The agent host's subscriptions over a real Zenoh router: one subscriber per key its vehicles
read, each sample handed to exactly the vehicles that read its key, a key's subscriber gone
with its last reader."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from protocol import Command, CommandReply, Keys, TargetState, UavState, decode, encode
from protocol.presets import load_preset
from protocol.zenoh_config import build_config, free_loopback_port, open_router
from uav_agent.host import AgentHost
from uav_agent.swarm import plan_assignments
from uav_agent.vehicle import Vehicle

pytestmark = pytest.mark.timeout(60)

KEYS = Keys("subs-test")
RING = ["uav-1", "uav-2", "uav-3", "uav-4"]


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    port = free_loopback_port()
    router = open_router(port)
    conf = build_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    host_session, peer = zenoh.open(conf), zenoh.open(conf)
    yield host_session, peer
    for s in (host_session, peer, router):
        s.close()  # type: ignore[no-untyped-call]


def _state(uav_id: str, seq: int) -> UavState:
    return UavState(
        uav_id=uav_id, seq=seq, t_s=0.1 * seq, stamp_ns=time.time_ns(), x_m=100.0 + seq, y_m=0.0, z_m=120.0,
        heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="tracking",
    )  # fmt: skip


def _drain_until(host: AgentHost, done: object, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        host._drain(time.monotonic())
        if callable(done) and done():
            return
        time.sleep(0.02)
    raise AssertionError("samples did not arrive")


def test_one_subscriber_per_key_each_sample_to_exactly_its_readers(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    host_session, peer = sessions
    spec = load_preset("paper-4uav-ring")
    vehicles = [Vehicle(u.id, u.position_m[0], u.position_m[1], u.heading_rad) for u in spec.uavs]
    host = AgentHost(host_session, vehicles[:3], keys=KEYS)  # uav-4 flies elsewhere
    cmds = dict(plan_assignments(spec, mission_id="m-1", t0_ns=time.time_ns(), time_scale=1.0, target_id="t-1"))
    nbs = {}
    for v in vehicles[:3]:
        ok, why = v.handle(cmds[v.uav_id], time.time_ns(), dt_s=0.05)
        assert ok, why
        assert v.mission is not None
        nbs[v.uav_id] = set(v.mission.neighbour_ids)
        host._sync_subscriptions(v)
    try:
        target_key = KEYS.target_state("t-1")
        readers = {key: sorted(r.uav_id for r in sub.readers) for key, sub in host._subs.items()}
        expected: dict[str, list[str]] = {target_key: ["uav-1", "uav-2", "uav-3"]}
        for uid, ids in nbs.items():
            for nb in ids:
                expected.setdefault(KEYS.uav_state(nb), []).append(uid)
        assert readers == {k: sorted(v) for k, v in expected.items()}
        assert len(host._subs) == len(expected) < sum(len(ids) + 1 for ids in nbs.values())  # shared keys
        time.sleep(0.5)  # routes to the new subscribers

        pubs = {u: peer.declare_publisher(KEYS.uav_state(u)) for u in RING}
        for seq in range(3):
            for u in RING:
                pubs[u].put(encode(_state(u, seq)))
        peer.put(target_key, encode(TargetState(target_id="t-1", seq=0, t_s=0.0, stamp_ns=1, x_m=5.0, y_m=6.0,
                                                vx_mps=0.0, vy_mps=0.0)))  # fmt: skip
        peer.put(KEYS.uav_state("uav-1"), b"not json")

        def everyone_heard() -> bool:
            return all(
                v.target is not None and all(n in v.neighbours and v.neighbours[n].seq == 2 for n in nbs[v.uav_id])
                for v in vehicles[:3]
            )

        _drain_until(host, everyone_heard)
        for v in vehicles[:3]:
            assert set(v.neighbours) == nbs[v.uav_id]  # only its own neighbours, however many read a key
            assert set(v.received) == {KEYS.uav_state(n) for n in nbs[v.uav_id]} | {target_key}
            assert all(v.received[KEYS.uav_state(n)] == 3 for n in nbs[v.uav_id])
        sources = set(host.malformed.counts())
        assert sources == {f"{uid}<-{KEYS.uav_state('uav-1')}" for uid, ids in nbs.items() if "uav-1" in ids}

        # the last reader of a key leaves: its subscriber goes; a key still read stays
        leaving = vehicles[0]
        ok, why = leaving.handle(
            Command(op="release", command_id="rel", stamp_ns=time.time_ns(), t_s=0.0, mission_id="m-1"),
            time.time_ns(),
            dt_s=0.05,
        )
        assert ok, why
        host._sync_subscriptions(leaving)
        still = {KEYS.uav_state(n) for v in vehicles[1:3] for n in nbs[v.uav_id]} | {target_key}
        assert set(host._subs) == still
        assert all(leaving not in sub.readers for sub in host._subs.values())
        assert host.snapshot()["vehicles"][leaving.uav_id]["subscriptions"] == []
    finally:
        host.close()
    assert host._subs == {}


def test_same_host_neighbours_get_each_published_state_once_with_the_numbers_sent(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    """A ring flown inside one host: each state a vehicle publishes reaches its two readers in
    the host exactly once (not a second time back from the router) with the numbers an outside
    subscriber decodes, and outside subscribers still get every state."""
    host_session, peer = sessions
    spec = load_preset("paper-4uav-ring")
    vehicles = [Vehicle(u.id, u.position_m[0], u.position_m[1], u.heading_rad) for u in spec.uavs]
    host = AgentHost(host_session, vehicles, keys=KEYS)
    host.declare()
    seen: dict[str, list[UavState]] = {u: [] for u in RING}
    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        st = decode(sample.payload.to_bytes(), UavState)
        with lock:
            seen[st.uav_id].append(st)

    outside = peer.declare_subscriber(KEYS.all_uav_states, on_state)
    now = time.time_ns()
    for uid, cmd in plan_assignments(spec, mission_id="m-1", t0_ns=now, time_scale=1.0, target_id="t-1"):
        v = host.vehicles[uid]
        v.t0_ns = now
        for c in (cmd, Command(op="start", command_id=f"s-{uid}", stamp_ns=now, t_s=0.0)):
            ok, why = v.handle(c, now, dt_s=0.05)
            assert ok, why
        host._sync_subscriptions(v)
    try:
        time.sleep(0.5)  # routes to the subscribers
        host.run(max_wall_s=1.5)
        time.sleep(0.3)  # the last states reach the outside subscriber
        with lock:
            sent = {u: list(s) for u, s in seen.items()}
        for v in vehicles:
            assert v.seq >= 12 and len(sent[v.uav_id]) == v.seq  # ~15 states in 1.5 s, every one outside
            assert v.mission is not None
            for nb in v.mission.neighbour_ids:
                key = KEYS.uav_state(nb)
                assert v.received[key] == host.vehicles[nb].seq  # each state once, none echoed back
                last, got = sent[nb][-1], v.neighbours[nb]
                assert (got.x_m, got.y_m, got.vx_mps, got.vy_mps, got.t_s, got.seq) == (
                    last.x_m, last.y_m, last.vx_mps, last.vy_mps, last.t_s, last.seq,
                )  # fmt: skip
        assert not any(v.degraded for v in vehicles)
        assert len(host.latency_ns) == sum(v.seq for v in vehicles)  # one hand-over per state
        assert host.malformed.total == 0
    finally:
        outside.undeclare()
        host.close()


def test_a_host_does_not_start_a_thread_per_vehicle(sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    """Command queryables run on Zenoh's threads: 200 vehicles add no Python threads (a plain
    callable would get one each: 200 more), and each vehicle still answers its own commands."""
    import os

    host_session, peer = sessions
    vehicles = [Vehicle(f"t-{i}", 1000.0, 150.0 * i, 0.0) for i in range(200)]
    host = AgentHost(host_session, vehicles, keys=KEYS)
    before = len(os.listdir("/proc/self/task"))
    host.declare()
    loop = threading.Thread(target=host.run, kwargs={"max_wall_s": 20.0}, daemon=True)
    loop.start()
    try:
        assert len(os.listdir("/proc/self/task")) - before <= 2  # the loop and the stats queryable's thread
        time.sleep(0.3)
        for uid in ("t-0", "t-150", "t-199"):
            cmd = Command(op="hold", command_id=f"h-{uid}", stamp_ns=time.time_ns(), t_s=0.0)
            replies = [r for r in peer.get(KEYS.uav_cmd(uid), payload=encode(cmd), timeout=5.0) if r.ok is not None]
            assert len(replies) == 1, uid
            reply = decode(replies[0].ok.payload.to_bytes(), CommandReply)
            assert (reply.uav_id, reply.ok, reply.reason) == (uid, False, "hold needs mode 'tracking', not 'idle'")
    finally:
        host.stop()
        loop.join(10)
        host.close()
