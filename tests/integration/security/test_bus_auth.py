"""The authenticated, authorised bus on a real Zenoh router and real peers (docs/operations.md,
bus security; protocol.bus_auth): an anonymous client, one with a wrong password and an agent
host's credentials used for another host's UAV key are each refused, counted in samples
received and delivered, while the genuine traffic on the same bus gets through."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from protocol import Keys
from protocol.bus_auth import Identity, issue
from protocol.zenoh_config import build_config, free_loopback_port, open_router

KEYS = Keys()


class Counter:
    """Payloads received by one subscriber (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.payloads: list[bytes] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.payloads.append(sample.payload.to_bytes())

    def count(self, payload: bytes) -> int:
        with self.lock:
            return self.payloads.count(payload)

    def total(self) -> int:
        with self.lock:
            return len(self.payloads)


def _until(check: Callable[[], bool], timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if check():
            return True
        time.sleep(0.05)
    return check()


@pytest.fixture
def fleet(tmp_path: Path) -> dict[str, Path]:
    return issue(
        tmp_path / "bus",
        [
            Identity("router", "router"),
            Identity("station", "station"),
            Identity("host-1", "agent", uav_ids=("uav-1",), host_id="host-1"),
            Identity("host-2", "agent", uav_ids=("uav-2",), host_id="host-2"),
        ],
    )


@pytest.fixture
def bus(fleet: dict[str, Path]) -> Iterator[tuple[str, dict[str, zenoh.Session], dict[str, Counter]]]:
    """An authenticated router, the station (client) and two agent hosts (peers on their own
    loopback listeners), each subscribed to every UAV state."""
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with contextlib.ExitStack() as stack:
        router = open_router(port, credentials=fleet["router"])
        stack.callback(router.close)
        sessions: dict[str, zenoh.Session] = {}
        counters: dict[str, Counter] = {}
        for user, mode in (("station", "client"), ("host-1", "peer"), ("host-2", "peer")):
            conf = build_config(mode=mode, connect=[endpoint], credentials=fleet[user])  # type: ignore[arg-type]
            sessions[user] = zenoh.open(conf)
            stack.callback(sessions[user].close)
            counters[user] = Counter()
            sessions[user].declare_subscriber(KEYS.all_uav_states, counters[user])
        yield endpoint, sessions, counters


def _flow(sessions: dict[str, zenoh.Session], counters: dict[str, Counter], marker: bytes) -> None:
    """Genuine traffic reaches both other parties (so a 0 below is a refusal, not a slow bus)."""
    assert _until(
        lambda: (
            sessions["host-1"].put(KEYS.uav_state("uav-1"), marker)  # type: ignore[func-returns-value]
            or (counters["station"].count(marker) > 0 and counters["host-2"].count(marker) > 0)
        )
    ), "genuine uav-1 states never arrived: the authenticated bus does not carry traffic"


def test_anonymous_and_wrong_password_clients_are_refused(
    bus: tuple[str, dict[str, zenoh.Session], dict[str, Counter]],
) -> None:
    endpoint, sessions, counters = bus
    _flow(sessions, counters, b"genuine-1")
    wrong = build_config(mode="client", connect=[endpoint])
    wrong.insert_json5("transport/auth/usrpwd/user", '"host-1"')
    wrong.insert_json5("transport/auth/usrpwd/password", '"not-the-password"')
    for conf in (build_config(mode="client", connect=[endpoint]), wrong):
        with pytest.raises(zenoh.ZError):  # the router closes the handshake: no session at all
            zenoh.open(conf)
    # An anonymous *peer* opens (peers do not fail on a refused endpoint) but joins no one:
    anon = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        received = Counter()
        anon.declare_subscriber(KEYS.all_uav_states, received, allowed_origin=zenoh.Locality.REMOTE)
        for _ in range(50):
            anon.put(KEYS.uav_state("uav-1"), b"spoof-anonymous")
            anon.put(KEYS.uav_state("intruder-1"), b"spoof-anonymous")
        _flow(sessions, counters, b"genuine-2")  # after every spoof was sent
        assert list(anon.info.routers_zid()) == [] and list(anon.info.peers_zid()) == []
        assert received.total() == 0  # it reads no state (its own puts are not counted: REMOTE only)
        assert all(c.count(b"spoof-anonymous") == 0 for c in counters.values())  # its puts reach no one
    finally:
        anon.close()  # type: ignore[no-untyped-call]


def test_a_host_cannot_publish_or_answer_for_another_hosts_uav(
    bus: tuple[str, dict[str, zenoh.Session], dict[str, Counter]],
) -> None:
    _endpoint, sessions, counters = bus
    _flow(sessions, counters, b"genuine-1")
    h1 = sessions["host-1"]
    for _ in range(50):
        h1.put(KEYS.uav_state("uav-2"), b"spoof-uav-2")
        h1.put(KEYS.uav_state("intruder-1"), b"spoof-intruder")
    h1_cmd = h1.declare_queryable(KEYS.uav_cmd("uav-2"), lambda q: q.reply(q.key_expr, b"forged-ack"))
    _flow(sessions, counters, b"genuine-2")
    assert counters["station"].count(b"spoof-uav-2") == 0 and counters["host-2"].count(b"spoof-uav-2") == 0
    assert counters["station"].count(b"spoof-intruder") == 0 and counters["host-2"].count(b"spoof-intruder") == 0
    assert counters["station"].count(b"genuine-2") > 0  # the same host's own key still flows
    replies = list(sessions["station"].get(KEYS.uav_cmd("uav-2"), timeout=1.5))
    assert [r.ok for r in replies if r.ok is not None] == []  # the forged answer never reached the station
    h1_cmd.undeclare()  # type: ignore[no-untyped-call]
    h2_cmd = sessions["host-2"].declare_queryable(KEYS.uav_cmd("uav-2"), lambda q: q.reply(q.key_expr, b"ack"))
    try:
        assert _until(
            lambda: any(r.ok is not None for r in sessions["station"].get(KEYS.uav_cmd("uav-2"), timeout=1.0))
        ), "the owner's answer must get through"
    finally:
        h2_cmd.undeclare()  # type: ignore[no-untyped-call]


def test_a_peer_listener_refuses_anonymous_links_and_keeps_neighbour_data_without_the_router(
    tmp_path: Path, fleet: dict[str, Path]
) -> None:
    port, p1 = free_loopback_port(), free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_router(port, credentials=fleet["router"])
    h1 = zenoh.open(
        build_config(mode="peer", connect=[endpoint], listen=[f"tcp/127.0.0.1:{p1}"], credentials=fleet["host-1"])
    )
    h2 = zenoh.open(build_config(mode="peer", connect=[endpoint], credentials=fleet["host-2"]))
    try:
        at_h1, at_h2 = Counter(), Counter()
        h1.declare_subscriber(KEYS.all_uav_states, at_h1)
        h2.declare_subscriber(KEYS.all_uav_states, at_h2)
        assert _until(lambda: h2.put(KEYS.uav_state("uav-2"), b"n") or at_h1.count(b"n") > 0)  # type: ignore[func-returns-value]
        anon = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{p1}"]))  # straight at host-1
        anon_got = Counter()
        anon.declare_subscriber(KEYS.all_uav_states, anon_got, allowed_origin=zenoh.Locality.REMOTE)
        for _ in range(50):
            anon.put(KEYS.uav_state("uav-2"), b"spoof-direct")
        router.close()  # type: ignore[no-untyped-call]
        assert _until(lambda: h1.put(KEYS.uav_state("uav-1"), b"after") or at_h2.count(b"after") > 0), (  # type: ignore[func-returns-value]
            "the hosts' direct link must carry neighbour data without the router (DESIGN §4)"
        )
        for _ in range(20):
            h1.put(KEYS.uav_state("uav-2"), b"spoof-peer")
            h1.put(KEYS.uav_state("uav-1"), b"after-2")
        assert _until(lambda: at_h2.count(b"after-2") >= 20)
        assert at_h2.count(b"spoof-peer") == 0  # host-2's own ACL drops it on the direct link
        assert at_h1.count(b"spoof-direct") == 0 and anon_got.total() == 0
        assert list(anon.info.peers_zid()) == []
        anon.close()  # type: ignore[no-untyped-call]
    finally:
        for s in (h1, h2, router):
            with contextlib.suppress(zenoh.ZError):
                s.close()  # type: ignore[no-untyped-call]


def _cli(*argv: str, timeout_s: float = 30.0, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    import os

    clean = {k: v for k, v in os.environ.items() if not k.startswith("SKYRING_")}
    return subprocess.run(
        [sys.executable, "-m", "skyring.cli", *argv],
        capture_output=True, text=True, timeout=timeout_s, env={**clean, **(env or {})},
    )  # fmt: skip


def test_the_router_refuses_to_start_unauthenticated_or_with_a_readable_file(
    tmp_path: Path, fleet: dict[str, Path]
) -> None:
    port = str(free_loopback_port())
    r = _cli("router", "--listen", f"tcp/127.0.0.1:{port}")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no bus credentials" in r.stderr, r.stderr
    fleet["router"].chmod(0o644)
    r = _cli("router", "--listen", f"tcp/127.0.0.1:{port}", "--credentials", str(fleet["router"]))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "readable by others (mode 0644)" in r.stderr, r.stderr
    fleet["router"].chmod(0o600)
    password = fleet["router"].read_text()
    for argv in (["agent", "--count", "1", "--duration", "0.5"], ["target", "--id", "t", "--duration", "0.5"]):
        r = _cli(*argv, "--connect", f"tcp/127.0.0.1:{port}")
        assert r.returncode == 2 and "no bus credentials" in r.stderr, r.stderr
        r = _cli(*argv, "--connect", f"tcp/127.0.0.1:{port}", env={"SKYRING_ZENOH_AUTH": "false"})
        assert r.returncode == 0 and "unauthenticated" in r.stderr, r.stderr
        assert password not in r.stderr
