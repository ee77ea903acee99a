"""Payload fuzz of a live deployed fleet (issue 13 item 7): every key kind the station and the agents
receive, and every WebSocket client message kind, with hypothesis-made bad input.

The fleet is :func:`tests.resilience.fleet.deployed_fleet` (``skyring router``, ``skyring serve`` as its
client with the storage worker, ``skyring target``, two ``skyring agent`` hosts flying the paper's
4-UAV ring). A Zenoh peer of the test publishes and asks on the real keys of that fleet
(:data:`RECEIVED`; the test fails when :class:`protocol.Keys` gains a key kind this table does not
name): UAV states on ``uav-1``'s key, target states on ``target-1``'s, commands to ``uav-1``,
queries to ``host-a``'s stats, liveliness tokens under ``alive/uav/``, and, as a UAV of the test
(``fuzz-1``), bad replies to the station's commands. Each payload is first decoded
by the test with the receiver's rules; only those the receiver must refuse are sent (the ones valid
by chance are counted and left out: a valid ``release`` would end the mission).

Invariants: every refused payload is counted once per receiving consumer — ``/metrics``
``skyring_telemetry_malformed_total`` (states, the storage worker) and ``skyring_bus_malformed_total``
(target states; a bad token at its PUT and its DELETE), each agent host's stats ``malformed`` (per
vehicle that reads the key: docs/wire.md §8, ``{reader}<-{key}``; commands ``{uav}<-cmd``) — and
every bad command gets an error reply and no ``CommandReply``; no stored telemetry row and no UAV
comes from a bad payload; no process dies or restarts; every UAV keeps publishing, ``tracking`` the
mission, never ``degraded``.

The WebSocket part sends hypothesis frames to the live ``skyring serve``: each is answered as
docs/api.md says (an ``error`` with the hub's own detail, ``pong``, ``subscribed``, close 1009 for
an oversize frame), never a 1011 or a dead server, while a second client keeps receiving state frames.
Hypothesis runs derandomized (the same examples in every run), without shrinking or a database.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from protocol import ENCODING, MAX_COMMAND_BYTES, Command, CommandReply, Keys, TargetState, UavState, decode, encode
from protocol.codec import DEFAULT_MAX_BYTES
from protocol.keys import ID_PATTERN
from protocol.zenoh_config import build_config, has_match
from tests.integration.system.conftest import ADMIN_TOKEN, System, wait_until
from tests.resilience.fleet import HOSTS, UAVS, Deployed, deployed_fleet
from tests.resilience.fuzz_payloads import bad_envelopes, key_checked, refused, token_chunks
from tests.resilience.ws_fuzz import fuzz_websocket

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

RECEIVED: dict[str, str] = {
    "uav_state": "the station's storage worker; agents reading a neighbour",
    "target_state": "the station's bus; agents of the target's mission",
    "uav_cmd": "the agent's command queryable; the station reads its replies",
    "agent_stats": "the agent host's stats queryable",
    "alive_uav": "the station's liveliness subscriber",
}
"""Key kinds (builders of :class:`protocol.Keys`) that the station or an agent receives: all fuzzed."""
NOT_RECEIVED: dict[str, str] = {"gcs_events": "published by the station; neither the station nor an agent subscribes"}
EXAMPLES = {
    "uav_state": 300,
    "target_state": 200,
    "uav_cmd": 200,
    "uav_cmd_reply": 40,
    "agent_stats": 30,
    "alive_uav": 40,
    "ws": 250,
}
"""Hypothesis examples per kind (the whole file: ~60-90 s on a loaded 2-core machine)."""
FUZZ = settings(
    derandomize=True,
    database=None,
    deadline=None,
    phases=[Phase.generate],
    suppress_health_check=list(HealthCheck),
)
KEYS = Keys()
TARGET = "target-1"
FUZZED_UAV = "uav-1"
HOST = "host-a"
FAKE_UAV = "fuzz-1"
"""A UAV of the test (a Zenoh peer with its token, states and command queryable) that answers commands badly."""


def test_every_key_kind_the_fleet_receives_is_fuzzed() -> None:
    builders = {
        name
        for name in dir(Keys)
        if not name.startswith(("_", "parse_", "all_")) and name != "prefix"
    }  # fmt: skip
    assert builders == set(RECEIVED) | set(NOT_RECEIVED), "a key kind was added: fuzz it here (or say why not)"
    assert set(EXAMPLES) == set(RECEIVED) | {"uav_cmd_reply", "ws"}


@dataclass
class Fleet:
    system: System
    deployed: Deployed
    session: zenoh.Session


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    system = System(Path(tmp_path_factory.mktemp("fuzz")))
    try:
        with deployed_fleet(system, system.workdir, time_scale=1.0) as deployed:
            session = zenoh.open(build_config(mode="peer", connect=[system.router]))
            try:
                yield Fleet(system, deployed, session)
            finally:
                session.close()  # type: ignore[no-untyped-call]
    finally:
        for name in reversed(list(system.procs)):
            system.stop(name)


def metric(system: System, name: str) -> float:
    for line in httpx.get(system.base + "/metrics", timeout=10).text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    raise AssertionError(f"{name} not in /metrics")


def host_malformed(fleet: Fleet, host: str, suffix: str) -> int:
    """Malformed payloads host ``host`` counted from sources ending with ``suffix``."""
    by_source = fleet.deployed.watcher.host_stats(host)["malformed"]["by_source"]
    return sum(n for src, n in by_source.items() if src.endswith(suffix))


def readers(fleet: Fleet, host: str, key: str) -> int:
    """How many vehicles of ``host`` read ``key`` (its stats' subscriptions)."""
    vehicles = fleet.deployed.watcher.host_stats(host)["vehicles"].values()
    return sum(key in v["subscriptions"] for v in vehicles)


def settle(read: Callable[[], float], expected: float, timeout_s: float = 30.0) -> float:
    """Wait until ``read()`` reaches ``expected``, then a moment more (a count may overshoot); its value."""
    wait_until(lambda: read() >= expected, timeout_s, 0.2)
    time.sleep(0.5)
    return read()


def fuzz(strategy: st.SearchStrategy[Any], examples: int, send: Callable[[Any], bool]) -> dict[str, int]:
    """Run ``send`` on ``examples`` hypothesis examples; it returns False for one it left out."""
    counts = {"sent": 0, "valid_skipped": 0}

    @settings(FUZZ, max_examples=examples)
    @given(strategy)
    def one(payload: Any) -> None:
        counts["sent" if send(payload) else "valid_skipped"] += 1

    one()
    return counts


def _publisher(fleet: Fleet, key: str) -> zenoh.Publisher:
    pub = fleet.session.declare_publisher(key, encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: has_match(pub), 10), key
    return pub


def _fuzz_puts(
    fleet: Fleet, key: str, valid: dict[str, Any], examples: int, decoder: Callable[[bytes], object]
) -> dict[str, int]:
    pub = _publisher(fleet, key)

    def send(payload: bytes) -> bool:
        if not refused(payload, decoder):
            return False
        pub.put(payload)
        time.sleep(0.004)  # <= 250/s: the agents' 64-sample ring channels never overflow between two loop passes
        return True

    try:
        return fuzz(bad_envelopes(valid, oversize_bytes=DEFAULT_MAX_BYTES), examples, send)
    finally:
        pub.undeclare()  # type: ignore[no-untyped-call]


def _agent_counts(fleet: Fleet, key: str) -> dict[str, tuple[int, int]]:
    """Per host: (malformed counted from ``key`` so far, vehicles reading ``key``)."""
    return {h: (host_malformed(fleet, h, f"<-{key}"), readers(fleet, h, key)) for h in HOSTS}


def _check_agents(fleet: Fleet, key: str, before: dict[str, tuple[int, int]], sent: int) -> dict[str, int]:
    assert sum(n for _, n in before.values()) >= 1, (key, before)  # some vehicle reads it
    grown: dict[str, int] = {}
    for h, (count0, n_readers) in before.items():
        now = settle(lambda h=h: host_malformed(fleet, h, f"<-{key}"), count0 + sent * n_readers)  # type: ignore[misc]
        grown[h] = int(now) - count0
        assert grown[h] == sent * n_readers, (h, key, grown[h], sent, n_readers)
    return grown


def test_bad_payloads_on_every_key_are_counted_and_the_fleet_keeps_flying(
    fleet: Fleet, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    system, watcher = fleet.system, fleet.deployed.watcher
    t_begin_mono, t_begin_ns = time.monotonic(), time.time_ns()
    report: dict[str, Any] = {"sent": {}, "valid_skipped": {}, "counted": {}}

    def note(kind: str, counts: dict[str, int], counted: Any) -> None:
        report["sent"][kind], report["valid_skipped"][kind] = counts["sent"], counts["valid_skipped"]
        report["counted"][kind] = counted

    # UAV states on a flying UAV's key: the storage worker, the Watcher and two agent readers refuse each
    state_key = KEYS.uav_state(FUZZED_UAV)
    newest = next(st for _, st in reversed(watcher.states) if st.uav_id == FUZZED_UAV)
    station0, refused0, agents0 = (
        metric(system, "skyring_telemetry_malformed_total"),
        watcher.refused,
        _agent_counts(fleet, state_key),
    )
    counts = _fuzz_puts(
        fleet,
        state_key,
        json.loads(encode(newest)),
        EXAMPLES["uav_state"],
        key_checked(type(newest), "uav_id", FUZZED_UAV),
    )
    station = settle(lambda: metric(system, "skyring_telemetry_malformed_total"), station0 + counts["sent"]) - station0
    assert station == counts["sent"] > EXAMPLES["uav_state"] // 2, (station, counts)
    assert watcher.refused - refused0 == counts["sent"]
    note("uav_state", counts, {"station": station, **_check_agents(fleet, state_key, agents0, counts["sent"])})

    # target states: the station's bus and every vehicle of the mission (it reads the target)
    target_key = KEYS.target_state(TARGET)
    valid_target = TargetState(
        target_id=TARGET, seq=10**6, t_s=1.0, stamp_ns=time.time_ns(), x_m=1.0, y_m=2.0, vx_mps=0.0, vy_mps=0.0
    )
    bus0, agents0 = metric(system, "skyring_bus_malformed_total"), _agent_counts(fleet, target_key)
    counts = _fuzz_puts(
        fleet,
        target_key,
        json.loads(encode(valid_target)),
        EXAMPLES["target_state"],
        key_checked(TargetState, "target_id", TARGET),
    )
    bus = settle(lambda: metric(system, "skyring_bus_malformed_total"), bus0 + counts["sent"]) - bus0
    assert bus == counts["sent"] > EXAMPLES["target_state"] // 2, (bus, counts)
    note("target_state", counts, {"station": bus, **_check_agents(fleet, target_key, agents0, counts["sent"])})

    # commands to a flying UAV: each one an error reply; nothing reaches the vehicle
    cmd_key = KEYS.uav_cmd(FUZZED_UAV)
    stats0 = watcher.host_stats(HOST)
    cmd0 = host_malformed(fleet, HOST, f"{FUZZED_UAV}<-cmd")
    hold = json.loads(encode(Command(op="hold", command_id="fuzz-1", stamp_ns=time.time_ns(), t_s=0.0)))
    errors: list[str] = []

    def ask(payload: bytes | None) -> bool:
        if payload is not None and not refused(payload, lambda p: decode(p, Command, max_bytes=MAX_COMMAND_BYTES)):
            return False
        if payload is None:
            replies = list(fleet.session.get(cmd_key, timeout=10.0))
        else:
            replies = list(fleet.session.get(cmd_key, payload=payload, encoding=ENCODING, timeout=10.0))
        assert len(replies) == 1 and replies[0].err is not None, [r.ok for r in replies]
        errors.append(replies[0].err.payload.to_bytes().decode())
        return True

    counts = fuzz(bad_envelopes(hold, oversize_bytes=MAX_COMMAND_BYTES), EXAMPLES["uav_cmd"], ask)
    assert ask(None)  # a query with no payload at all
    counts["sent"] += 1
    assert all(e.startswith("malformed command: ") for e in errors[:-1]), sorted(set(errors))[:5]
    assert errors[-1] == "command query needs a JSON Command payload"
    cmd = settle(lambda: host_malformed(fleet, HOST, f"{FUZZED_UAV}<-cmd"), cmd0 + counts["sent"]) - cmd0
    stats1 = watcher.host_stats(HOST)
    assert cmd == counts["sent"] and (stats1["commands"], stats1["refused"]) == (stats0["commands"], stats0["refused"])
    note("uav_cmd", counts, {HOST: cmd})

    # the stats queryable ignores what a query carries: every query answered with the host's counters
    stats_key = KEYS.agent_stats(HOST)
    malformed0 = stats1["malformed"]["total"]

    def stats_query(payload: bytes) -> bool:
        replies = list(fleet.session.get(stats_key, payload=payload, timeout=10.0))
        assert len(replies) == 1 and replies[0].ok is not None
        assert json.loads(replies[0].ok.payload.to_bytes())["host_id"] == HOST
        return True

    counts = fuzz(
        st.binary(max_size=4096) | bad_envelopes(hold, oversize_bytes=4096), EXAMPLES["agent_stats"], stats_query
    )
    assert watcher.host_stats(HOST)["malformed"]["total"] == malformed0  # a diagnostic query is no payload to judge
    note("agent_stats", counts, {HOST: 0})

    # liveliness tokens whose key is no alive-uav key: counted at the PUT and at the DELETE, no UAV made of them
    bus0 = metric(system, "skyring_bus_malformed_total")
    tokens: list[Any] = []
    zenoh_refused = 0

    def declare(chunk: str) -> bool:
        nonlocal zenoh_refused
        if ID_PATTERN.fullmatch(chunk):
            return False  # a valid id: a token of a UAV, not a malformed key
        try:
            tokens.append(fleet.session.liveliness().declare_token(f"{KEYS.prefix}/alive/uav/{chunk}"))
        except zenoh.ZError:
            zenoh_refused += 1  # not a key expression Zenoh accepts: nothing was sent
            return False
        return True

    counts = fuzz(token_chunks(), EXAMPLES["alive_uav"], declare)
    counts["sent"] = len(tokens)
    put = settle(lambda: metric(system, "skyring_bus_malformed_total"), bus0 + len(tokens)) - bus0
    for token in tokens:
        token.undeclare()
    both = settle(lambda: metric(system, "skyring_bus_malformed_total"), bus0 + 2 * len(tokens)) - bus0
    assert (put, both) == (len(tokens), 2 * len(tokens)) and len(tokens) > EXAMPLES["alive_uav"] // 2, (
        put,
        both,
        counts,
    )
    note("alive_uav", counts, {"station": both, "zenoh_refused_key": zenoh_refused})

    # the fleet kept flying, nothing died or restarted, nothing bad was stored
    t_end_mono = time.monotonic()
    window = watcher.between(t_begin_mono, t_end_mono)
    per_uav = {u: [s for s in window if s.uav_id == u] for u in UAVS}
    duration_s = t_end_mono - t_begin_mono
    for u, states in per_uav.items():
        assert len(states) >= 3.0 * duration_s, (u, len(states), duration_s)  # 10 Hz published; >= 3 Hz heard
        assert {s.mode for s in states} == {"tracking"} and {s.mission_id for s in states} == {
            fleet.deployed.mission_id
        }
        assert not any(s.degraded for s in states), u
        seqs = [s.seq for s in states]
        assert seqs == sorted(seqs), u
    assert all(p.poll() is None for p in system.procs.values()), {n: p.poll() for n, p in system.procs.items()}
    assert metric(system, "skyring_storage_worker_restarts_total") == 0.0
    mission = system.api("GET", f"/api/v1/missions/{fleet.deployed.mission_id}")
    assert mission["state"] == "running"
    assert sorted(u["uav_id"] for u in system.api("GET", "/api/v1/uavs")["uavs"]) == UAVS
    stored = _stored_since(system, t_begin_ns)
    real = {(s.uav_id, s.seq, s.stamp_ns, s.x_m) for _, s in watcher.states}
    assert stored and all(row in real for row in stored), [r for r in stored if r not in real][:3]
    for name in ("server", *HOSTS):
        assert "Traceback" not in system.log(name), system.log(name)
    report.update(duration_s=round(duration_s, 1), crashes=0, restarts=0, stored_rows_checked=len(stored),
                  states_heard_per_uav={u: len(s) for u, s in per_uav.items()}, load_1m=os.getloadavg()[0])  # fmt: skip
    resilience_report({"test": "payload_fuzz_zenoh", **report})


def _stored_since(system: System, since_ns: int) -> list[tuple[str, int, int, float]]:
    """Telemetry rows received at or after ``since_ns``: (uav_id, seq, stamp_ns, x_m)."""
    db = sqlite3.connect(f"file:{system.workdir / 'skyring.db'}?mode=ro", uri=True, timeout=10)
    try:
        rows = db.execute(
            "SELECT uav_id, seq, stamp_ns, x_m FROM telemetry WHERE received_ns >= ?", (since_ns,)
        ).fetchall()
    finally:
        db.close()
    return [(str(u), int(q), int(s), float(x)) for u, q, s, x in rows]


def test_bad_websocket_frames_get_the_documented_answers(
    fleet: Fleet, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    figures = fuzz_websocket(fleet.system, fleet.deployed.mission_id, EXAMPLES["ws"], FUZZ)
    assert all(p.poll() is None for p in fleet.system.procs.values())
    assert httpx.get(fleet.system.base + "/readyz", timeout=10).status_code == 200
    assert "Traceback" not in fleet.system.log("server"), fleet.system.log("server")
    resilience_report({"test": "payload_fuzz_ws", **figures, "crashes": 0, "load_1m": os.getloadavg()[0]})


def test_bad_command_replies_fail_the_command_and_are_counted(
    fleet: Fleet, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    """The station's side of a command: a UAV answers ``POST /uavs/{id}/commands`` with hypothesis-made
    replies; each command fails with 409 ``command_refused`` naming why (a reply is final: not retried,
    protocol.command_client.deliver), and those that do not decode are counted in
    ``skyring_bus_malformed_total`` (a decodable one answers another command: not malformed)."""
    system, session = fleet.system, fleet.session
    reply = [b""]
    queryable = session.declare_queryable(
        KEYS.uav_cmd(FAKE_UAV), lambda q: q.reply(q.key_expr, reply[0], encoding=ENCODING)
    )
    token = session.liveliness().declare_token(KEYS.alive_uav(FAKE_UAV))
    pub = _publisher(fleet, KEYS.uav_state(FAKE_UAV))
    stop = threading.Event()

    def fly() -> None:  # parked far from the ring, 10 states a second
        seq = 0
        while not stop.wait(0.1):
            pub.put(encode(_idle_state(seq)))
            seq += 1

    flying = threading.Thread(target=fly, daemon=True)
    flying.start()
    auth = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    malformed = 0

    def command(payload: bytes) -> bool:
        nonlocal malformed
        bad = refused(payload, lambda p: decode(p, CommandReply))
        reply[0] = payload
        r = httpx.post(f"{system.base}/api/v1/uavs/{FAKE_UAV}/commands", json={"op": "hold"}, headers=auth, timeout=60)
        assert (r.status_code, r.json()["code"]) == (409, "command_refused"), r.text  # a final answer, not retried
        assert ("malformed reply: " if bad else "reply is for command") in r.text, r.text
        malformed += bad
        return True

    try:
        uav_url = f"{system.base}/api/v1/uavs/{FAKE_UAV}"
        assert wait_until(lambda: httpx.get(uav_url, headers=auth, timeout=10).json().get("link") == "active", 30)
        bus0 = metric(system, "skyring_bus_malformed_total")
        template = CommandReply(command_id="api.hold.0", uav_id=FAKE_UAV, ok=True, reason="", stamp_ns=1, t_s=0.0,
                                mode="hold")  # fmt: skip
        counts = fuzz(bad_envelopes(json.loads(encode(template)), oversize_bytes=DEFAULT_MAX_BYTES),
                      EXAMPLES["uav_cmd_reply"], command)  # fmt: skip
        counted = settle(lambda: metric(system, "skyring_bus_malformed_total"), bus0 + malformed) - bus0
    finally:
        stop.set()
        flying.join(timeout=5)
        for entity in (pub, token, queryable):
            entity.undeclare()  # type: ignore[no-untyped-call]
    assert counted == malformed > EXAMPLES["uav_cmd_reply"] // 2, (counted, malformed, counts)
    assert all(p.poll() is None for p in system.procs.values())
    assert "Traceback" not in system.log("server"), system.log("server")
    resilience_report({"test": "payload_fuzz_command_replies", "sent": counts["sent"], "malformed": malformed,
                       "counted": counted, "decodable_for_another_command": counts["sent"] - malformed,
                       "crashes": 0, "load_1m": os.getloadavg()[0]})  # fmt: skip


def _idle_state(seq: int) -> UavState:
    return UavState(uav_id=FAKE_UAV, seq=seq, t_s=0.0, stamp_ns=time.time_ns(), x_m=5000.0, y_m=5000.0, z_m=100.0,
                    heading_rad=0.0, airspeed_mps=0.0, turn_rate_radps=0.0, vx_mps=0.0, vy_mps=0.0, mode="idle",
                    mission_id=None, slot=None, degraded=False, estimate_x_mps=0.0, estimate_y_mps=0.0, range_m=None,
                    bearing_rad=None)  # fmt: skip
