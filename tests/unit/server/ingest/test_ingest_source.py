"""The station's state sources: StateCallbacks, the in-memory bus's batches, LocalIngest over an in-process
Zenoh router, and RelayedIngest (the storage worker's relay as a Bus source) with a scripted worker
process writing real relay frames on a real pipe."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from protocol import ENCODING, Keys, UavState, encode
from protocol.zenoh_config import free_loopback_port, open_router
from server.bus.base import StateCallbacks
from server.bus.memory_bus import InMemoryBus
from server.bus.zenoh_bus import ZenohBus
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.ingest.source import LocalIngest, RelayedIngest
from server.ingest.storage_process import COUNTER_KEYS, StorageProcess
from server.store import TelemetryWriter, make_engine, repo, upgrade
from server.store.outage import OUTAGE_GAUGES
from tests.unit.server.conftest import StateFactory
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(60)

METRIC_KEYS = {*COUNTER_KEYS, "queue_depth", "queue_maxsize", "max_lag_s", *OUTAGE_GAUGES}
"""What ``/metrics`` reads from ``Station.counters()`` (server/api/routes/health.py)."""


def test_state_callbacks_deliver_batches_whole_and_one_by_one(make_state: StateFactory) -> None:
    cbs = StateCallbacks()
    batches: list[list[int]] = []
    singles: list[int] = []

    def picky(state: UavState) -> None:
        if state.seq == 1:
            raise RuntimeError("a consumer's bug")
        singles.append(state.seq)

    reg_batch = cbs.on_states(lambda states: batches.append([s.seq for s in states]))
    reg_single = cbs.on_state(picky)
    assert len(cbs) == 2
    cbs.deliver([make_state("uav-1", seq=s) for s in range(3)])
    assert batches == [[0, 1, 2]]
    assert singles == [0, 2]  # the state it failed on is skipped, not the rest of the batch
    reg_single.cancel()
    cbs.deliver([make_state("uav-1", seq=3)])
    assert singles == [0, 2] and batches == [[0, 1, 2], [3]]
    reg_batch.cancel()
    assert len(cbs) == 0


def test_the_in_memory_bus_hands_an_injected_batch_to_the_inbox_at_one_receipt_time(
    bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    with BusInbox(bus) as inbox:
        got: list[list[str]] = []
        bus.on_states(lambda states: got.append([s.uav_id for s in states]))
        bus.inject_states([make_state("uav-1"), make_state("uav-2"), make_state("uav-1")])
        bus.inject_state(make_state("uav-3"))
        assert got == [["uav-1", "uav-2", "uav-1"], ["uav-3"]]
        stats = inbox.drain_into(registry)
    assert stats.states == 3 and inbox.coalesced == 1
    assert [r.uav_id for r in registry.records()] == ["uav-1", "uav-2", "uav-3"]
    assert registry.get("uav-1").last_state.seq == 1  # type: ignore[union-attr]


# -- LocalIngest ------------------------------------------------------------------------------


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    with open_router(free_loopback_port()) as s:
        yield s


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'ingest.db'}"
    upgrade(url)
    return url


def test_local_ingest_counts_stores_then_delivers_every_sample_once_through_the_bus(
    session: zenoh.Session, db_url: str, make_state: StateFactory
) -> None:
    engine = make_engine(db_url)
    ingest = LocalIngest(session, Keys(), TelemetryWriter(engine, max_delay_s=0.02))
    bus = ZenohBus(session, Keys(), states=ingest)
    one: list[tuple[str, int]] = []
    many: list[int] = []
    bus.on_state(lambda s: one.append((s.uav_id, s.seq)))
    reg = bus.on_states(lambda states: many.append(len(states)))
    try:
        for seq in (0, 1, 2, 5):  # 3 and 4 lost on the way
            session.put(
                "skyring/uav/uav-1/state", encode(make_state("uav-1", seq=seq, mission_id="m1")), encoding=ENCODING
            )
        session.put("skyring/uav/uav-2/state", b"{not json", encoding=ENCODING)
        assert wait_until(lambda: len(one) == 4 and ingest.malformed.total == 1, 5.0), (one, ingest.counters())
        assert one == [("uav-1", 0), ("uav-1", 1), ("uav-1", 2), ("uav-1", 5)]
        assert many == [1, 1, 1, 1]  # a subscriber's samples come one by one
        assert ingest.writer.flush(timeout=10)
        c = ingest.counters()
        assert set(c) == METRIC_KEYS
        assert {k: c[k] for k in ("received", "decoded", "malformed", "gaps", "out_of_order", "written")} == {
            "received": 5.0, "decoded": 4.0, "malformed": 1.0, "gaps": 2.0, "out_of_order": 0.0, "written": 4.0,
        }  # fmt: skip
        assert bus.malformed.total == 0  # the bus declared no state subscriber of its own: nothing counted twice
        with engine.connect() as conn:
            assert repo.telemetry_count_by_uav(conn, "m1") == {"uav-1": 4}
        h = ingest.health()
        assert (h.storing, h.hearing, h.deaf_since_mono_s, h.worker_restarts) == ("ok", True, None, None)
        with ingest.listening():  # hears already: nothing changes
            ingest.poll()
        reg.cancel()
    finally:
        bus.close()
        ingest.close()
        engine.dispose()
    assert ingest.health().storing == "stopped"
    session.put("skyring/uav/uav-1/state", encode(make_state("uav-1", seq=6)), encoding=ENCODING)
    time.sleep(0.2)
    assert len(one) == 4  # closed: the subscriber is gone


# -- RelayedIngest ----------------------------------------------------------------------------

FAKE_WORKER = r"""
import json, sys, time
from protocol import UavState
from server.ingest.relay import RelaySender

args = sys.argv[1:]
relay = RelaySender(int(args[args.index("--relay-fd") + 1]), period_s=0.01)
exit_after_s = float(args[args.index("--exit-after-s") + 1]) if "--exit-after-s" in args else None
report = {"received": 12, "decoded": 11, "malformed": 1, "written": 10, "gaps": 2, "out_of_order": 1,
          "dropped": 0, "batches": 3, "write_errors": 0, "queue_depth": 1, "queue_maxsize": 100,
          "max_lag_s": 0.05, "linked": True}
print(json.dumps({"ready": True}), flush=True)
print(json.dumps(report), flush=True)
relay.put([UavState(uav_id=f"uav-{i}", seq=7, t_s=1.0, stamp_ns=1, x_m=float(i), y_m=0.0, z_m=100.0,
                    heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0,
                    mode="tracking", mission_id="m1") for i in range(3)])
start = time.monotonic()
while exit_after_s is None or time.monotonic() - start < exit_after_s:
    time.sleep(0.1)
    print(json.dumps(report), flush=True)
relay.close()
"""


def _fake_storage(*extra: str) -> StorageProcess:
    storage = StorageProcess(database_url="sqlite://", prefix="skyring")
    storage.argv = [sys.executable, "-c", FAKE_WORKER, *extra]  # the worker's protocol, scripted
    return storage


def test_the_relay_is_a_bus_source_with_the_workers_counters_and_health(session: zenoh.Session) -> None:
    storage = _fake_storage()
    ingest = RelayedIngest(storage, session, Keys())
    with pytest.raises(ValueError, match="another consumer"):
        RelayedIngest(storage, session, Keys())
    bus = ZenohBus(session, Keys(), states=ingest)
    one: list[tuple[str, int, str | None]] = []
    many: list[list[str]] = []
    threads: set[str] = set()

    def on_state(s: UavState) -> None:
        threads.add(threading.current_thread().name)
        one.append((s.uav_id, s.seq, s.mission_id))

    bus.on_state(on_state)
    bus.on_states(lambda states: many.append([s.uav_id for s in states]))
    h = ingest.health()
    assert (h.storing, h.hearing, h.worker_restarts) == ("storage worker stopped (restarting)", False, 0)
    try:
        storage.start()
        assert wait_until(lambda: len(one) == 3 and ingest.health().hearing, 10.0), (one, ingest.health())
        assert one == [("uav-0", 7, "m1"), ("uav-1", 7, "m1"), ("uav-2", 7, "m1")]
        assert many == [["uav-0", "uav-1", "uav-2"]]  # one relay frame, one batch
        assert threads == {"skyring-storage-relay"}
        h = ingest.health()
        assert (h.storing, h.hearing, h.deaf_since_mono_s, h.worker_restarts) == ("ok", True, None, 0)
        c = ingest.counters()
        assert set(c) == METRIC_KEYS
        assert {k: c[k] for k in ("received", "decoded", "malformed", "written", "gaps", "queue_depth")} == {
            "received": 12.0, "decoded": 11.0, "malformed": 1.0, "written": 10.0, "gaps": 2.0, "queue_depth": 1.0,
        }  # fmt: skip
    finally:
        bus.close()
        ingest.close()
    assert not storage.alive
    assert ingest.health().storing == "storage worker stopped (restarting)"


def test_a_dead_relaying_worker_is_restarted_by_poll_and_its_counters_carry_on(session: zenoh.Session) -> None:
    storage = _fake_storage("--exit-after-s", "0.3")
    ingest = RelayedIngest(storage, session, Keys())
    frames: list[int] = []
    ingest.on_states(lambda states: frames.append(len(states)))
    try:
        storage.start()
        assert wait_until(lambda: frames == [3] and not storage.alive, 10.0), frames
        h = ingest.health()
        assert not h.hearing and h.deaf_since_mono_s is not None and h.deaf_since_mono_s > 0
        ingest.poll()
        assert ingest.health().worker_restarts == 1
        assert wait_until(lambda: frames == [3, 3], 10.0), frames  # the new worker relays to the same callbacks
        assert wait_until(lambda: ingest.counters()["received"] == 24.0, 10.0), ingest.counters()
    finally:
        ingest.close()


def test_listening_hears_the_fleet_directly_until_the_block_ends(
    session: zenoh.Session, make_state: StateFactory
) -> None:
    ingest = RelayedIngest(StorageProcess(database_url="sqlite://", prefix="skyring"), session, Keys())
    got: list[int] = []
    ingest.on_state(lambda s: got.append(s.seq))
    key = "skyring/uav/uav-1/state"
    with ingest.listening():
        session.put(key, encode(make_state("uav-1", seq=0)), encoding=ENCODING)
        session.put(key, b"{garbage", encoding=ENCODING)
        assert wait_until(lambda: got == [0] and ingest.malformed.total == 1, 5.0), got
    session.put(key, encode(make_state("uav-1", seq=1)), encoding=ENCODING)
    time.sleep(0.2)
    assert got == [0]  # the direct subscriber is gone with the block (the worker never started)
