"""The shared command client (protocol.command_client, docs/wire.md §7) over REAL Zenoh on 127.0.0.1.

A router and two peers on loopback: one peer plays the agents (a scripted queryable per UAV),
the other sends with :class:`CommandClient`. Retries, the timeout, a refusal, a lost reply, an
error reply, a reply that does not fit, and a batch with one silent UAV.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest
import zenoh

from protocol import ENCODING, Command, CommandReply, Keys, build_config, decode, encode, free_loopback_port, has_match
from protocol.command_client import AttemptFailed, CommandClient, CommandPolicy, deliver, zenoh_attempt
from protocol.zenoh_config import open_router
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(60)

KEYS = Keys()
STAMP = 1_765_000_000_000_000_000

# what a scripted agent does with one query: "ack", "refuse", "lose" (keep the query unanswered
# until the get times out), "err" (reply_err), "wrong_id" (an ack for another command_id)
Script = list[str]


@dataclass
class Agent:
    """A scripted agent's queryable: one action per query received, the last one repeated."""

    uav_id: str
    script: Script
    seen: list[str] = field(default_factory=list)
    held: list[zenoh.Query] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_query(self, query: zenoh.Query) -> None:
        payload = query.payload
        cmd = decode(payload.to_bytes() if payload is not None else b"", Command)
        with self.lock:
            self.seen.append(cmd.command_id)
            action = self.script[min(len(self.seen), len(self.script)) - 1]
        if action == "lose":
            with self.lock:
                self.held.append(query)  # unanswered: the get waits for its timeout
            return
        if action == "err":
            query.reply_err(b"malformed command: scripted")
            return
        ok = action in ("ack", "wrong_id")
        reply = CommandReply(
            command_id=cmd.command_id if action != "wrong_id" else "another-id",
            uav_id=self.uav_id,
            ok=ok,
            reason="" if ok else f"{cmd.op} needs mode 'tracking', not 'idle'",
            stamp_ns=STAMP,
            t_s=cmd.t_s,
            mode="hold" if ok else "idle",
        )
        query.reply(query.key_expr, encode(reply), encoding=ENCODING)


@dataclass
class Net:
    router: zenoh.Session
    agents: zenoh.Session
    station: zenoh.Session


def _peer(port: int) -> zenoh.Session:
    s = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
    assert wait_until(lambda: len(s.info.routers_zid()) == 1, 5.0, 0.005), "peer never reached the router"
    return s


@pytest.fixture(scope="module")
def net() -> Iterator[Net]:
    port = free_loopback_port()
    router = open_router(port)
    n = Net(router, _peer(port), _peer(port))
    yield n
    for s in (n.station, n.agents, n.router):
        s.close()  # type: ignore[no-untyped-call]


@pytest.fixture
def agent(net: Net) -> Iterator[Callable[[str, Script], Agent]]:
    declared: list[tuple[zenoh.Queryable[None], Agent]] = []

    def make(uav_id: str, script: Script) -> Agent:
        a = Agent(uav_id, script)
        q = net.agents.declare_queryable(KEYS.uav_cmd(uav_id), a.on_query)
        querier = net.station.declare_querier(KEYS.uav_cmd(uav_id))
        assert wait_until(lambda: has_match(querier), 5.0, 0.005), "queryable never matched"
        querier.undeclare()  # type: ignore[no-untyped-call]
        declared.append((q, a))
        return a

    yield make
    for q, a in declared:
        q.undeclare()  # type: ignore[no-untyped-call]
        a.held.clear()


def _cmd(op: str = "hold", command_id: str = "c-1") -> Command:
    return Command(op=op, command_id=command_id, stamp_ns=STAMP, t_s=2.5, mission_id="m-1")  # type: ignore[arg-type]


def _client(net: Net, sleeps: list[float], *, timeout_s: float = 0.4, attempts: int = 3) -> CommandClient:
    return CommandClient(
        net.station, KEYS, CommandPolicy(timeout_s=timeout_s, attempts=attempts, retry_delay_s=0.1), sleep=sleeps.append
    )


def test_ack_on_the_first_attempt_carries_the_reply(net: Net, agent: Callable[[str, Script], Agent]) -> None:
    a = agent("cc-ack", ["ack"])
    sleeps: list[float] = []
    r = _client(net, sleeps).send("cc-ack", _cmd("hold", "ack-1"))
    assert (r.outcome, r.attempts, r.mode, r.reason, r.command_id, r.stamp_ns) == ("ok", 1, "hold", "", "ack-1", STAMP)
    assert r.reply is not None and r.reply.uav_id == "cc-ack" and r.reply.t_s == 2.5
    assert a.seen == ["ack-1"] and sleeps == []


def test_lost_reply_is_retried_with_the_same_command_id(net: Net, agent: Callable[[str, Script], Agent]) -> None:
    a = agent("cc-lost", ["lose", "ack"])
    sleeps: list[float] = []
    t0 = time.monotonic()
    r = _client(net, sleeps, timeout_s=0.4).send("cc-lost", _cmd("hold", "lost-1"))
    waited = time.monotonic() - t0
    assert (r.outcome, r.attempts, r.mode) == ("ok", 2, "hold")
    assert a.seen == ["lost-1", "lost-1"]
    assert sleeps == [0.1]
    assert waited >= 0.4  # the first get ran to its timeout


def test_silent_uav_times_out_after_every_attempt(net: Net, agent: Callable[[str, Script], Agent]) -> None:
    a = agent("cc-silent", ["lose"])
    sleeps: list[float] = []
    t0 = time.monotonic()
    r = _client(net, sleeps, timeout_s=0.3, attempts=3).send("cc-silent", _cmd("hold", "s-1"))
    waited = time.monotonic() - t0
    assert (r.outcome, r.attempts, r.reason, r.reply, r.mode) == ("no_reply", 3, "no reply within 0.3 s", None, None)
    assert a.seen == ["s-1"] * 3
    assert sleeps == [0.1, 0.1]  # between attempts, not after the last
    assert 0.9 <= waited < 5.0


def test_refusal_is_final(net: Net, agent: Callable[[str, Script], Agent]) -> None:
    a = agent("cc-refuse", ["refuse", "ack"])
    r = _client(net, []).send("cc-refuse", _cmd("resume", "r-1"))
    assert (r.outcome, r.attempts, r.mode) == ("refused", 1, "idle")
    assert r.reason == "resume needs mode 'tracking', not 'idle'"
    assert r.reply is not None and not r.reply.ok
    assert a.seen == ["r-1"]


def test_error_reply_and_a_reply_for_another_command_are_final(net: Net, agent: Callable[[str, Script], Agent]) -> None:
    err = agent("cc-err", ["err", "ack"])
    r = _client(net, []).send("cc-err", _cmd())
    assert (r.outcome, r.attempts, r.reason) == ("refused", 1, "error reply: malformed command: scripted")
    assert err.seen == ["c-1"]
    wrong = agent("cc-wrong", ["wrong_id", "ack"])
    r = _client(net, []).send("cc-wrong", _cmd("hold", "mine"))
    assert (r.outcome, r.attempts) == ("refused", 1)
    assert r.reason == "reply is for command 'another-id', not 'mine'"
    assert wrong.seen == ["mine"]


def test_nobody_answering_is_told_apart_from_a_timeout(net: Net) -> None:
    t0 = time.monotonic()
    answer = zenoh_attempt(net.station, KEYS, "cc-nobody", _cmd(), 2.0)
    assert answer == AttemptFailed(f"no reply: nothing answers on {KEYS.uav_cmd('cc-nobody')}")
    assert time.monotonic() - t0 < 1.0


def test_send_all_one_silent_uav_does_not_hold_up_the_others(net: Net, agent: Callable[[str, Script], Agent]) -> None:
    for uid in ("cc-b1", "cc-b3", "cc-b4"):
        agent(uid, ["ack"])
    agent("cc-b2", ["lose"])
    t0 = time.monotonic()
    results = _client(net, [], timeout_s=0.5, attempts=2).send_all(
        {u: _cmd("hold", f"b-{u}") for u in ("cc-b1", "cc-b2", "cc-b3", "cc-b4")}
    )
    waited = time.monotonic() - t0
    assert list(results) == ["cc-b1", "cc-b2", "cc-b3", "cc-b4"]
    assert {u: (r.outcome, r.attempts) for u, r in results.items()} == {
        "cc-b1": ("ok", 1),
        "cc-b2": ("no_reply", 2),
        "cc-b3": ("ok", 1),
        "cc-b4": ("ok", 1),
    }
    assert waited < 2 * 0.5 + 2.0  # the silent UAV's two timeouts, not a sequential sum


def test_deliver_policy_with_a_scripted_attempt() -> None:
    answers: list[CommandReply | AttemptFailed] = [AttemptFailed("no reply within 1 s"), AttemptFailed("down")]
    calls: list[tuple[str, str, float]] = []

    def attempt(uav_id: str, command: Command, timeout_s: float) -> CommandReply | AttemptFailed:
        calls.append((uav_id, command.command_id, timeout_s))
        return answers[min(len(calls), len(answers)) - 1]

    r = deliver(attempt, "u-1", _cmd("hold", "x"), CommandPolicy(timeout_s=1.0, attempts=4, retry_delay_s=0.0))
    assert (r.outcome, r.attempts, r.reason) == ("no_reply", 4, "down")
    assert calls == [("u-1", "x", 1.0)] * 4
