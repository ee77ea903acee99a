"""The wire contract over REAL Zenoh on 127.0.0.1 (DESIGN §4): no mocks.

A router opened in Python and peers connected to it, as in a deployment (agents are peers).
Every wait polls a condition until a deadline; every loop is bounded in count and time.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TypeVar

import pytest
import zenoh

from protocol import (
    ENCODING,
    Command,
    CommandReply,
    DecodeError,
    Keys,
    MalformedCounter,
    UavState,
    build_config,
    decode,
    encode,
    free_loopback_port,
    has_match,
    open_router,
)
from tests.waiting import wait_until as poll

pytestmark = pytest.mark.timeout(60)

KEYS = Keys()
STAMP = 1_765_000_000_000_000_000


def wait_until(condition: Callable[[], bool], *, timeout_s: float, step_s: float = 0.005) -> bool:
    """Poll ``condition`` until true or ``timeout_s`` elapsed; returns the last result."""
    return poll(condition, timeout_s, step_s)


def open_peer(router_port: int) -> zenoh.Session:
    session = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{router_port}"]))
    assert wait_until(lambda: len(session.info.routers_zid()) == 1, timeout_s=5.0), "peer never reached the router"
    return session


@dataclass
class Net:
    port: int
    router: zenoh.Session
    a: zenoh.Session
    b: zenoh.Session


def _open_net() -> Net:
    port = free_loopback_port()
    router = open_router(port)
    return Net(port, router, open_peer(port), open_peer(port))


def _close(*sessions: zenoh.Session) -> None:
    for s in sessions:
        if not s.is_closed():
            s.close()


@pytest.fixture(scope="module")
def net() -> Iterator[Net]:
    n = _open_net()
    yield n
    _close(n.a, n.b, n.router)


def state(seq: int, uav_id: str = "uav-1") -> UavState:
    return UavState(
        uav_id=uav_id, seq=seq, t_s=0.1 * seq, stamp_ns=STAMP + seq, x_m=300.0, y_m=float(seq), z_m=120.0,
        heading_rad=1.0, airspeed_mps=20.0, turn_rate_radps=0.0667, vx_mps=0.0, vy_mps=20.0, mode="tracking",
        mission_id="m-1", slot=0, range_m=300.0, bearing_rad=0.0,
    )  # fmt: skip


T = TypeVar("T")


def drain(q: queue.Queue[T], n: int, *, timeout_s: float) -> list[T]:
    """Up to ``n`` items from ``q``, waiting at most ``timeout_s`` in total."""
    out: list[T] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        try:
            out.append(q.get(timeout=max(0.0, deadline - time.monotonic())))
        except queue.Empty:
            break
    return out


def test_state_published_with_block_and_json_is_decoded_on_the_other_peer(net: Net) -> None:
    received: queue.Queue[tuple[str, UavState, str, zenoh.CongestionControl, int]] = queue.Queue()
    malformed = MalformedCounter()
    main_thread = threading.get_ident()

    def on_sample(sample: zenoh.Sample) -> None:  # runs on a Zenoh thread: decode and hand over
        key = str(sample.key_expr)
        try:
            msg = decode(sample.payload.to_bytes(), UavState)
        except DecodeError as e:
            malformed.record(key, e.reason)
            return
        received.put((key, msg, str(sample.encoding), sample.congestion_control, threading.get_ident()))

    sub = net.b.declare_subscriber(KEYS.all_uav_states, on_sample)
    pub = net.a.declare_publisher(
        KEYS.uav_state("uav-1"), encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK
    )
    try:
        assert pub.congestion_control == zenoh.CongestionControl.BLOCK
        assert wait_until(lambda: has_match(pub), timeout_s=5.0), "subscriber never matched the publisher"
        pub.put(b'{"v": 1, "kind": "uav_state"}')  # malformed: counted, not fatal
        sent = [state(seq) for seq in range(20)]
        for msg in sent:
            pub.put(encode(msg))
        got = drain(received, len(sent), timeout_s=5.0)
        assert [g[1] for g in got] == sent  # all, in order: no loss with BLOCK
        key, _, encoding, cc, thread_id = got[0]
        assert KEYS.parse_uav_state(key) == "uav-1"
        assert encoding == "application/json"
        assert cc == zenoh.CongestionControl.BLOCK
        assert thread_id != main_thread  # callbacks run on a Zenoh-owned thread
        assert wait_until(lambda: malformed.total == 1, timeout_s=2.0)
        assert malformed.counts() == {KEYS.uav_state("uav-1"): 1}
    finally:
        pub.undeclare()
        sub.undeclare()


def test_liveliness_token_seen_and_gone_within_3_s(net: Net) -> None:
    events: queue.Queue[tuple[str | None, zenoh.SampleKind]] = queue.Queue()
    sub = net.b.liveliness().declare_subscriber(
        KEYS.all_alive_uavs, lambda s: events.put((KEYS.parse_alive_uav(s.key_expr), s.kind))
    )
    agent = open_peer(net.port)
    try:
        token = agent.liveliness().declare_token(KEYS.alive_uav("uav-7"))
        assert drain(events, 1, timeout_s=3.0) == [("uav-7", zenoh.SampleKind.PUT)]

        # a late subscriber asks for history and still sees the existing token
        late: queue.Queue[str | None] = queue.Queue()
        late_sub = net.a.liveliness().declare_subscriber(
            KEYS.all_alive_uavs, lambda s: late.put(KEYS.parse_alive_uav(s.key_expr)), history=True
        )
        assert drain(late, 1, timeout_s=3.0) == ["uav-7"]
        late_sub.undeclare()

        t_close = time.monotonic()
        agent.close()
        assert drain(events, 1, timeout_s=3.0) == [("uav-7", zenoh.SampleKind.DELETE)]
        assert time.monotonic() - t_close < 3.0
        del token
    finally:
        _close(agent)
        sub.undeclare()


def _agent_queryable(session: zenoh.Session, uav_id: str) -> zenoh.Queryable[None]:
    """A minimal agent-side handler: ack hold, refuse what it cannot do, reply_err on garbage."""

    def on_query(query: zenoh.Query) -> None:
        payload = query.payload
        try:
            cmd = decode(payload.to_bytes() if payload is not None else b"", Command)
        except DecodeError as e:
            query.reply_err(e.reason.encode())
            return
        if cmd.op == "hold":
            reply = CommandReply(
                command_id=cmd.command_id, uav_id=uav_id, ok=True, reason="", stamp_ns=STAMP, t_s=cmd.t_s, mode="hold"
            )
        else:
            reply = CommandReply(
                command_id=cmd.command_id, uav_id=uav_id, ok=False, reason=f"{cmd.op} needs an assignment",
                stamp_ns=STAMP, t_s=cmd.t_s, mode="idle",
            )  # fmt: skip
        query.reply(query.key_expr, encode(reply), encoding=ENCODING)

    return session.declare_queryable(KEYS.uav_cmd(uav_id), on_query)


def _ask(querier: zenoh.Querier, payload: bytes) -> list[zenoh.Reply]:
    return list(querier.get(payload=payload, encoding=ENCODING))


def test_queryable_answers_get_with_command_reply(net: Net) -> None:
    queryable = _agent_queryable(net.a, "uav-1")
    querier = net.b.declare_querier(KEYS.uav_cmd("uav-1"), timeout=2.0)
    try:
        assert wait_until(lambda: has_match(querier), timeout_s=5.0), "queryable never matched"

        replies = _ask(querier, encode(Command(op="hold", command_id="c-1", stamp_ns=STAMP, t_s=4.0)))
        assert len(replies) == 1
        sample = replies[0].ok
        assert sample is not None
        assert str(sample.encoding) == "application/json"
        assert KEYS.parse_uav_cmd(sample.key_expr) == "uav-1"
        assert decode(sample.payload.to_bytes(), CommandReply) == CommandReply(
            command_id="c-1", uav_id="uav-1", ok=True, reason="", stamp_ns=STAMP, t_s=4.0, mode="hold"
        )

        replies = _ask(querier, encode(Command(op="start", command_id="c-2", stamp_ns=STAMP, t_s=5.0)))
        refusal = decode(replies[0].ok.payload.to_bytes(), CommandReply)  # type: ignore[union-attr]
        assert (refusal.ok, refusal.reason, refusal.command_id) == (False, "start needs an assignment", "c-2")

        replies = _ask(querier, b'{"v": 2, "kind": "command", "op": "assign"}')
        assert len(replies) == 1 and replies[0].ok is None
        err = replies[0].err
        assert err is not None
        assert "invalid command" in err.payload.to_string()
    finally:
        querier.undeclare()
        queryable.undeclare()


def test_has_match_reflects_the_other_side(net: Net) -> None:
    # zenoh-python 1.10 returns a MatchingStatus object (always truthy) despite its bool stub
    querier = net.b.declare_querier(KEYS.uav_cmd("uav-9"), timeout=1.0)
    pub = net.b.declare_publisher(KEYS.uav_state("uav-9"))
    try:
        assert has_match(querier) is False
        assert has_match(pub) is False
        queryable = net.a.declare_queryable(KEYS.uav_cmd("uav-9"), lambda q: None)
        sub = net.a.declare_subscriber(KEYS.all_uav_states, lambda s: None)
        assert wait_until(lambda: has_match(querier) and has_match(pub), timeout_s=5.0)
        queryable.undeclare()
        sub.undeclare()
        assert wait_until(lambda: not has_match(querier) and not has_match(pub), timeout_s=5.0)
    finally:
        querier.undeclare()
        pub.undeclare()


def test_get_without_queryable_returns_no_reply_within_timeout(net: Net) -> None:
    t0 = time.monotonic()
    replies = list(net.b.get(KEYS.uav_cmd("nobody"), payload=b"{}", encoding=ENCODING, timeout=1.0))
    assert replies == []
    assert time.monotonic() - t0 < 2.0


def test_peer_links_survive_router_loss() -> None:
    """DESIGN §4: neighbour data must flow between agent peers with the router gone."""
    n = _open_net()
    try:
        # gossip through the router gives the peers a direct link to each other
        assert wait_until(lambda: n.b.zid() in n.a.info.peers_zid(), timeout_s=5.0), "no direct peer link"
        received: queue.Queue[int] = queue.Queue()
        sub = n.b.declare_subscriber(
            KEYS.uav_state("uav-2"), lambda s: received.put(decode(s.payload.to_bytes(), UavState).seq)
        )
        alive: queue.Queue[zenoh.SampleKind] = queue.Queue()
        live_sub = n.b.liveliness().declare_subscriber(KEYS.all_alive_uavs, lambda s: alive.put(s.kind))
        token = n.a.liveliness().declare_token(KEYS.alive_uav("uav-2"))
        pub = n.a.declare_publisher(
            KEYS.uav_state("uav-2"), encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK
        )
        assert wait_until(lambda: has_match(pub), timeout_s=5.0)
        assert drain(alive, 1, timeout_s=3.0) == [zenoh.SampleKind.PUT]
        pub.put(encode(state(0, "uav-2")))
        assert drain(received, 1, timeout_s=3.0) == [0]

        n.router.close()
        assert wait_until(lambda: n.a.info.routers_zid() == [], timeout_s=5.0)
        assert n.b.zid() in n.a.info.peers_zid()

        for seq in range(1, 11):
            pub.put(encode(state(seq, "uav-2")))
        assert drain(received, 10, timeout_s=3.0) == list(range(1, 11))
        assert alive.empty()  # the token did not disappear with the router
        pub.undeclare()
        sub.undeclare()
        live_sub.undeclare()
        del token
    finally:
        _close(n.a, n.b, n.router)


def test_open_router_on_a_taken_port_raises_oserror(net: Net) -> None:
    with pytest.raises(OSError, match=f"cannot open a Zenoh router on tcp/127.0.0.1:{net.port}"):
        open_router(net.port)
