"""The telemetry storage process (server.ingest.worker via server.ingest.storage_process.StorageProcess) over a
real Zenoh router and a real SQLite file: every sample stored, counters, monotonic counters across
a restart after SIGKILL, clean stop, bad arguments."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from protocol import ENCODING, Keys, UavState, encode
from protocol.zenoh_config import build_config, free_loopback_port, has_match, open_router
from server.bus.zenoh_bus import ZenohBus
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.ingest.source import LocalIngest, RelayedIngest, open_ingest
from server.ingest.storage_process import StorageProcess, router_endpoint_for
from server.settings import Settings
from server.store import make_engine, repo, upgrade
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(120)


def _wait(cond: Callable[[], bool], timeout_s: float = 15.0) -> bool:
    return wait_until(cond, timeout_s)


def _state(uav: str, seq: int) -> bytes:
    return encode(UavState(
        uav_id=uav, seq=seq, t_s=0.1 * seq, stamp_ns=time.time_ns(), x_m=1.0, y_m=2.0, z_m=3.0, heading_rad=0.0,
        airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
    ))  # fmt: skip


@pytest.fixture
def setup(tmp_path: Path) -> Iterator[tuple[str, str, zenoh.Session]]:
    port = free_loopback_port()
    url = f"sqlite:///{tmp_path / 'store.db'}"
    upgrade(url)
    with open_router(port) as router:
        yield f"tcp/127.0.0.1:{port}", url, router


def test_every_sample_is_stored_with_gaps_and_malformed_counted(setup: tuple[str, str, zenoh.Session]) -> None:
    endpoint, url, _ = setup
    storage = StorageProcess(database_url=url, prefix="skyring", connect=[endpoint], max_delay_s=0.05)
    storage.start()
    assert storage.ready and storage.alive
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        pub = peer.declare_publisher(Keys().uav_state("uav-1"), encoding=ENCODING,
                                     congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
        assert _wait(lambda: has_match(pub))
        for seq in range(3000):
            if seq not in (100, 101):  # two lost on the way
                pub.put(_state("uav-1", seq))
        pub.put(b"{garbage")
        assert _wait(lambda: storage.counters()["written"] == 2998), storage.counters()
        c = storage.counters()
        assert (c["received"], c["decoded"], c["malformed"], c["gaps"], c["dropped"]) == (2999, 2998, 1, 2, 0)
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        storage.stop()
    assert not storage.alive
    engine = make_engine(url)
    with engine.connect() as conn:
        cov = repo.seq_coverage(conn, None, "uav-1")
    assert (cov.min_seq, cov.max_seq, cov.rows, cov.distinct) == (0, 2999, 2998, 2998)


def test_a_killed_worker_is_restarted_and_counters_stay_monotonic(setup: tuple[str, str, zenoh.Session]) -> None:
    endpoint, url, _ = setup
    storage = StorageProcess(database_url=url, prefix="skyring", connect=[endpoint], max_delay_s=0.05)
    storage.start()
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        pub = peer.declare_publisher(Keys().uav_state("uav-2"), encoding=ENCODING)
        assert _wait(lambda: has_match(pub))
        for seq in range(100):
            pub.put(_state("uav-2", seq))
        assert _wait(lambda: storage.counters()["written"] == 100)
        pid = storage.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert _wait(lambda: not storage.alive)
        assert storage.check() is True and storage.restarts == 1
        assert _wait(lambda: storage.ready and storage.pid != pid)
        assert storage.counters()["written"] == 100  # the dead worker's count is kept
        assert _wait(lambda: has_match(pub))
        for seq in range(100, 150):
            pub.put(_state("uav-2", seq))
        assert _wait(lambda: storage.counters()["written"] == 150), storage.counters()
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        storage.stop()


def test_the_worker_relays_the_newest_state_of_each_uav(setup: tuple[str, str, zenoh.Session]) -> None:
    """on_states: what the worker decodes reaches the station on the relay pipe, newest per UAV;
    every sample is still stored; the feed is trusted only while the worker runs, and again after a
    restart on a new pipe."""
    endpoint, url, _ = setup
    relayed: list[UavState] = []
    storage = StorageProcess(
        database_url=url, prefix="skyring", connect=[endpoint], max_delay_s=0.05, on_states=relayed.extend
    )
    assert not storage.feeding
    storage.start()
    assert _wait(lambda: storage.feeding), storage.counters()
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        pubs = {u: peer.declare_publisher(Keys().uav_state(u), encoding=ENCODING,
                                          congestion_control=zenoh.CongestionControl.BLOCK)
                for u in ("uav-1", "uav-2")}  # fmt: skip
        assert _wait(lambda: all(has_match(p) for p in pubs.values()))
        for seq in range(500):
            for u, pub in pubs.items():
                pub.put(_state(u, seq))
        pubs["uav-1"].put(b"{garbage")
        assert _wait(lambda: storage.counters()["written"] == 1000), storage.counters()

        def newest() -> dict[str, int]:
            out: dict[str, int] = {}
            for st in relayed:
                out[st.uav_id] = st.seq
            return out

        assert _wait(lambda: newest() == {"uav-1": 499, "uav-2": 499}), newest()
        per_uav = {u: [st.seq for st in relayed if st.uav_id == u] for u in pubs}
        for u, seqs in per_uav.items():
            assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), (u, seqs[:20])
            assert 1 <= len(seqs) <= 500  # coalesced, never more than published
        assert all(isinstance(st, UavState) for st in relayed)

        pid = storage.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert _wait(lambda: not storage.feeding)
        assert storage.check() is True
        assert _wait(lambda: storage.feeding and storage.pid != pid)
        assert _wait(lambda: all(has_match(p) for p in pubs.values()))
        before = len(relayed)
        pubs["uav-2"].put(_state("uav-2", 500))
        assert _wait(lambda: any(st.seq == 500 for st in relayed[before:])), relayed[before:]
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        storage.stop()
    assert not storage.feeding


def test_the_worker_does_not_outlive_its_parent(setup: tuple[str, str, zenoh.Session]) -> None:
    """stdin is the parent's pipe: when it closes (the parent died), the worker stops by itself."""
    endpoint, url, _ = setup
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.ingest.worker", "--database-url", url, "--connect", endpoint],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stdin is not None
    assert b'"ready": true' in proc.stdout.readline()
    proc.stdin.close()
    assert proc.wait(timeout=30) == 0


def test_a_held_worker_waits_for_the_store_and_the_router_until_released(tmp_path: Path) -> None:
    """issue 16 target 6: spawned before the store is migrated and before the router listens (as the
    station spawns it), a held worker opens neither; released once both exist, it stores."""
    port = free_loopback_port()
    url = f"sqlite:///{tmp_path / 'store.db'}"
    storage = StorageProcess(database_url=url, prefix="skyring", connect=[f"tcp/127.0.0.1:{port}"], max_delay_s=0.05)
    storage.start(wait=False, hold=True)
    try:
        assert storage.held
        assert not _wait(lambda: storage.ready or not storage.alive, 3.0)  # held: neither ready nor failed
        assert not (tmp_path / "store.db").exists()  # the store was not opened
        upgrade(url)
        with open_router(port) as router:
            storage.release()
            assert not storage.held
            assert _wait(lambda: storage.ready and storage.report_age_s() < 1.0), storage.counters()
            pub = router.declare_publisher(Keys().uav_state("uav-1"), encoding=ENCODING,
                                           congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
            assert _wait(lambda: has_match(pub))
            for seq in range(50):
                pub.put(_state("uav-1", seq))
            assert _wait(lambda: storage.counters()["written"] == 50), storage.counters()
            storage.stop()
    finally:
        storage.stop()
    assert not storage.alive


def test_a_held_worker_stopped_before_its_release_exits_having_opened_nothing(tmp_path: Path) -> None:
    """The station failed to start (or stopped) before releasing it: the worker ends with status 0,
    with no store file created and no error logged as a crash."""
    url = f"sqlite:///{tmp_path / 'never.db'}"
    storage = StorageProcess(database_url=url, prefix="skyring", connect=[f"tcp/127.0.0.1:{free_loopback_port()}"])
    storage.start(wait=False, hold=True)
    pid = storage.pid
    assert pid is not None and storage.alive
    storage.stop()
    assert not storage.alive and not storage.held
    assert storage._proc is not None and storage._proc.returncode == 0  # by itself, not by the SIGTERM
    assert not (tmp_path / "never.db").exists()


def test_hold_and_wait_together_are_refused(tmp_path: Path) -> None:
    storage = StorageProcess(database_url=f"sqlite:///{tmp_path / 'x.db'}", prefix="skyring")
    with pytest.raises(ValueError, match="held worker"):
        storage.start(wait=True, hold=True)
    assert not storage.alive


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--report-s", "0"], "--report-s"), (["--channel-size", "0"], "--channel-size"),
     (["--connect", "nowhere"], "endpoint"), (["--relay-fd", "987"], "--relay-fd 987"),
     (["--hold-fd", "986"], "--hold-fd 986")],
)  # fmt: skip
def test_bad_arguments_exit_2_with_one_line(tmp_path: Path, args: list[str], needle: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "server.ingest.worker", "--database-url", f"sqlite:///{tmp_path / 'x.db'}", *args],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and needle in r.stderr, r.stderr


def test_router_endpoint_for() -> None:
    assert router_endpoint_for(["tcp/127.0.0.1:7447"]) == "tcp/127.0.0.1:7447"
    assert router_endpoint_for(["tcp/0.0.0.0:7000"]) == "tcp/127.0.0.1:7000"
    assert router_endpoint_for(["tcp/127.0.0.1:0"]) is None
    assert router_endpoint_for(["tcp/127.0.0.1:0", "tcp/[::1]:7448"]) == "tcp/[::1]:7448"


@pytest.mark.parametrize("ingest_process", [True, False], ids=["relayed", "local"])
def test_the_station_hears_states_through_its_bus_either_way_decoded_once(
    setup: tuple[str, str, zenoh.Session], ingest_process: bool
) -> None:
    """open_ingest as the station wires it: the bus takes its states from the ingest (the storage
    worker's relay, or a subscriber of this process); a published sample is decoded, counted and
    stored once, and its newest state per UAV reaches the bus's callbacks and the fleet registry."""
    endpoint, url, router = setup
    settings = Settings(
        database_url=url, zenoh_listen=[endpoint], ingest_process=ingest_process, writer_max_delay_s=0.05
    )
    engine = make_engine(url)
    ingest = open_ingest(settings, engine, router, Keys())
    assert isinstance(ingest, RelayedIngest if ingest_process else LocalIngest)
    bus = ZenohBus(router, Keys(), states=ingest)
    inbox = BusInbox(bus)
    registry = FleetRegistry()
    newest: dict[str, int] = {}
    bus.on_state(lambda s: newest.__setitem__(s.uav_id, max(s.seq, newest.get(s.uav_id, -1))))
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        assert _wait(lambda: ingest.health().hearing), ingest.health()
        assert ingest.health().worker_restarts == (0 if ingest_process else None)
        pubs = {u: peer.declare_publisher(Keys().uav_state(u), encoding=ENCODING,
                                          congestion_control=zenoh.CongestionControl.BLOCK)
                for u in ("uav-1", "uav-2")}  # fmt: skip
        assert _wait(lambda: all(has_match(p) for p in pubs.values()))
        for seq in range(300):
            for u, pub in pubs.items():
                pub.put(_state(u, seq))
            time.sleep(0.001)
        assert _wait(lambda: newest == {"uav-1": 299, "uav-2": 299}), newest
        assert _wait(lambda: ingest.counters()["written"] == 600), ingest.counters()
        c = ingest.counters()
        assert (c["received"], c["decoded"], c["gaps"], c["malformed"], c["dropped"]) == (600, 600, 0, 0, 0)
        inbox.drain_into(registry)
        assert {u: r.last_state.seq for u in pubs if (r := registry.get(u)) is not None and r.last_state} == {
            "uav-1": 299, "uav-2": 299,
        }  # fmt: skip
        with engine.connect() as conn:
            assert repo.telemetry_count_by_uav(conn, None) == {"uav-1": 300, "uav-2": 300}
        assert ingest.health().storing == "ok"
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        inbox.close()
        bus.close()
        ingest.close()
        engine.dispose()


def _at(uav: str, seq: int, x_m: float) -> bytes:
    return encode(UavState(
        uav_id=uav, seq=seq, t_s=0.1 * seq, stamp_ns=time.time_ns(), x_m=x_m, y_m=0.0, z_m=3.0, heading_rad=0.0,
        airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
    ))  # fmt: skip


@pytest.mark.parametrize("gate", [True, False])
def test_the_worker_stores_no_impossible_state_unless_its_gate_is_off(
    setup: tuple[str, str, zenoh.Session], gate: bool
) -> None:
    """20 states 2 m apart, then 5 at x = 5000 m: quarantined and not stored by the gate, all stored
    without it (``SKYRING_PLAUSIBILITY_GATE=false`` reaches the worker as ``--no-gate``)."""
    endpoint, url, _ = setup
    storage = StorageProcess(database_url=url, prefix="skyring", connect=[endpoint], max_delay_s=0.05, gate=gate)
    assert ("--no-gate" in storage.argv) is (not gate)
    storage.start()
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        pub = peer.declare_publisher(Keys().uav_state("uav-9"), encoding=ENCODING,
                                     congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
        assert _wait(lambda: has_match(pub))
        for seq in range(25):
            pub.put(_at("uav-9", seq, 2.0 * seq if seq < 20 else 5000.0))
        stored = 20 if gate else 25
        assert _wait(lambda: storage.counters()["decoded"] == 25 and storage.counters()["written"] == stored), (
            storage.counters()
        )
        time.sleep(0.3)  # nothing more comes
        assert storage.counters()["written"] == stored
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        storage.stop()
    with make_engine(url).connect() as conn:
        cov = repo.seq_coverage(conn, None, "uav-9")
    assert (cov.rows, cov.max_seq) == (stored, stored - 1)


def _m1(uav: str, seq: int, x_m: float) -> bytes:
    return encode(UavState(
        uav_id=uav, seq=seq, t_s=0.1 * seq, stamp_ns=time.time_ns(), x_m=x_m, y_m=0.0, z_m=3.0, heading_rad=0.0,
        airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="tracking", mission_id="m1",
    ))  # fmt: skip


def test_the_worker_judges_with_the_missions_limits_it_is_told_and_relays_only_what_it_admits(
    setup: tuple[str, str, zenoh.Session],
) -> None:
    """One judge per state (server.ingest.gate_link): told mission m1's limits (30 m/s, real time), the
    worker quarantines a 20 m step in 0.1 s — plausible for the fleet's limits (27.5 m), not for m1's
    (9.5 m) — stores and relays none of it, and notes it for the station; a restarted worker is told
    the limits again."""
    from protocol.plausible import limits_for

    endpoint, url, _ = setup
    relayed: list[UavState] = []
    storage = StorageProcess(
        database_url=url, prefix="skyring", connect=[endpoint], max_delay_s=0.05, on_states=relayed.extend
    )
    storage.set_limits({"m1": limits_for(airspeed_max_mps=30.0, turn_rate_max_radps=0.3, time_scale=1.0)})
    storage.start()
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        pub = peer.declare_publisher(Keys().uav_state("uav-5"), encoding=ENCODING,
                                     congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
        assert _wait(lambda: has_match(pub))

        def judged(base: int, workers: int) -> None:
            for seq in range(base, base + 10):
                pub.put(_m1("uav-5", seq, 2.0 * seq))  # 20 m/s
            pub.put(_m1("uav-5", base + 10, 2.0 * (base + 9) + 20.0))  # 20 m in 0.1 s: 200 m/s
            assert _wait(lambda: storage.counters()["quarantined_speed"] == workers), storage.counters()
            assert _wait(lambda: storage.counters()["written"] == 10 * workers), storage.counters()
            assert storage.take_quarantined() == {"uav-5": (1, "speed")}  # with the same report
            assert all(st.seq % 100 != 10 for st in relayed)  # never relayed

        judged(0, 1)
        pid = storage.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert _wait(lambda: not storage.alive)
        assert storage.check() is True
        assert _wait(lambda: storage.ready and storage.pid != pid and storage.feeding)
        assert _wait(lambda: has_match(pub))
        judged(100, 2)  # the new worker was told m1's limits at its start
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        storage.stop()


@pytest.mark.parametrize("run", range(3))
def test_a_worker_stopped_by_sigterm_and_stdin_together_ends_cleanly(
    setup: tuple[str, str, zenoh.Session], run: int
) -> None:
    """A station's stop: stdin closes and SIGTERM comes at the same moment, while the main thread waits
    between two reports (every 10 ms here): the worker ends by itself, status 0. Its handler used to call
    ``Event.set`` itself, which deadlocks when the signal lands while the main thread holds the event's
    lock inside ``stop.wait`` (a worker seen orphaned for 47 min after a bench's stop: main thread and
    parent watch both waiting for that lock); it now only wakes a thread (``skyring.runtime.on_shutdown``).
    The race is too narrow to hit on purpose: this guards the clean stop, the unit tests of
    ``on_shutdown`` the mechanism."""
    endpoint, url, _ = setup
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.ingest.worker", "--database-url", url, "--connect", endpoint,
         "--report-s", "0.01"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stdin is not None
    assert b'"ready": true' in proc.stdout.readline()
    reader = subprocess.Popen(["cat"], stdin=proc.stdout, stdout=subprocess.DEVNULL)  # keep its reports flowing
    try:
        time.sleep(0.2 + 0.013 * run)
        proc.stdin.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.wait(timeout=10)
