"""TelemetryWriter against real SQLite and PostgreSQL: completeness, batching, back-pressure,
failures and shutdown."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from typing import Any

from sqlalchemy import Connection, Engine, event

from protocol.messages import UavState
from server.store import repo
from server.store.db import make_engine
from server.store.writer import TelemetryWriter

StateFactory = Callable[..., UavState]
Waiter = Callable[..., bool]


class SlowDbWriter(TelemetryWriter):
    """A writer whose database takes ``delay_s`` longer for every batch (it really writes)."""

    delay_s = 0.2

    def write_rows(self, conn: Connection, rows: Sequence[dict[str, Any]]) -> None:
        time.sleep(self.delay_s)
        super().write_rows(conn, rows)


def _stored_seqs(engine: Engine, mission_id: str, uav_id: str) -> list[int]:
    with engine.connect() as conn:
        return [s.seq for s in repo.telemetry_rows(conn, mission_id, uav_id=uav_id)]


def test_every_one_of_20000_samples_from_100_uavs_is_stored_in_batches(
    engine: Engine, make_state: StateFactory
) -> None:
    uavs = [f"uav-{i}" for i in range(100)]
    samples = [make_state(u, seq) for seq in range(200) for u in uavs]  # interleaved, as received
    commits = 0

    def on_commit(_conn: Any) -> None:
        nonlocal commits
        commits += 1

    event.listen(engine, "commit", on_commit)
    with TelemetryWriter(engine, maxsize=50_000) as writer:
        accepted = [writer.offer(s, mission_id="m-1") for s in samples]
        assert writer.flush(timeout=60)
        stats = writer.stats()
    event.remove(engine, "commit", on_commit)

    assert all(accepted)
    assert stats["received"] == stats["accepted"] == stats["written"] == 20_000
    assert stats["dropped"] == 0 and stats["write_errors"] == 0
    assert stats["batches"] == commits  # one transaction per batch, never one per sample
    assert stats["batches"] >= 2  # at most DEFAULT_BATCH_SIZE (10000) rows each
    assert stats["written"] / stats["batches"] > 20
    assert 0 < stats["max_lag_s"] < 60 and stats["last_batch_s"] > 0
    with engine.connect() as conn:
        assert repo.telemetry_count_by_uav(conn, "m-1") == {u: 200 for u in uavs}
        for u in uavs:
            coverage = repo.seq_coverage(conn, "m-1", u)
            assert coverage == (0, 199, 200, 200) and coverage.complete, u


def test_full_queue_rejects_without_blocking_and_counts_exactly(engine: Engine, make_state: StateFactory) -> None:
    samples = [make_state("uav-1", seq) for seq in range(300)]
    with SlowDbWriter(engine, maxsize=10, batch_size=5, max_delay_s=0.01) as writer:
        results: list[bool] = []
        slowest_offer_s = 0.0
        for s in samples:
            t0 = time.perf_counter()
            results.append(writer.offer(s, mission_id="m-1"))
            slowest_offer_s = max(slowest_offer_s, time.perf_counter() - t0)
        assert writer.flush(timeout=30)
        stats = writer.stats()

    rejected = results.count(False)
    accepted_seqs = [s.seq for s, ok in zip(samples, results, strict=True) if ok]
    assert rejected > 0
    assert 10 <= len(accepted_seqs) <= 10 + 2 * 5  # the queue, plus what the writer already took
    assert stats["dropped"] == stats["dropped_queue_full"] == rejected
    assert stats["received"] == 300 and stats["accepted"] == stats["written"] == len(accepted_seqs)
    assert slowest_offer_s < SlowDbWriter.delay_s / 2  # offer never waited for the database
    assert _stored_seqs(engine, "m-1", "uav-1") == accepted_seqs


def test_a_blocking_offer_waits_for_room_and_loses_nothing(engine: Engine, make_state: StateFactory) -> None:
    """``block_s`` (the storage worker's mode): a full queue makes the producer wait, not drop."""
    samples = [make_state("uav-1", seq) for seq in range(60)]
    SlowDbWriter.delay_s = 0.05
    try:
        with SlowDbWriter(engine, maxsize=10, batch_size=5, max_delay_s=0.01) as writer:
            t0 = time.perf_counter()
            results = [writer.offer(s, mission_id="m-1", block_s=5.0) for s in samples]
            waited_s = time.perf_counter() - t0
            assert writer.flush(timeout=30)
            stats = writer.stats()
    finally:
        SlowDbWriter.delay_s = 0.2
    assert all(results) and stats["dropped"] == 0 and stats["written"] == 60
    assert waited_s > 0.05 * (60 - 10) / 5 * 0.5  # the producer was held back by the database
    assert _stored_seqs(engine, "m-1", "uav-1") == list(range(60))


def test_a_blocking_offer_gives_up_after_block_s(engine: Engine, make_state: StateFactory) -> None:
    with SlowDbWriter(engine, maxsize=2, batch_size=1, max_delay_s=0.01) as writer:
        results = [writer.offer(make_state("uav-1", seq), mission_id="m-1", block_s=0.01) for seq in range(20)]
        assert writer.flush(timeout=30)
        stats = writer.stats()
    assert results.count(False) == stats["dropped_queue_full"] > 0


def test_offer_many_blocks_in_pieces_and_stores_every_state_under_its_mission(
    engine: Engine, make_state: StateFactory
) -> None:
    """A batch bigger than the queue is queued piece by piece as room appears (block_s), each state
    under the mission it names; without block_s what finds no room is dropped and counted."""
    batch = [make_state("uav-1", seq, mission_id="m-1") for seq in range(40)]
    batch += [make_state("uav-2", seq, mission_id=None) for seq in range(10)]  # no mission
    SlowDbWriter.delay_s = 0.02
    try:
        with SlowDbWriter(engine, maxsize=10, batch_size=5, max_delay_s=0.01) as writer:
            assert writer.offer_many(batch, block_s=5.0) == 50
            assert writer.flush(timeout=30)
            stats = writer.stats()
            assert (stats["received"], stats["accepted"], stats["written"], stats["dropped"]) == (50, 50, 50, 0)
        with SlowDbWriter(engine, maxsize=10, batch_size=5, max_delay_s=0.01) as writer:
            more = [make_state("uav-3", seq, mission_id="m-1") for seq in range(30)]
            queued = writer.offer_many(more)
            assert writer.flush(timeout=30)
            stats = writer.stats()
    finally:
        SlowDbWriter.delay_s = 0.2
    assert 10 <= queued < 30
    assert stats["dropped_queue_full"] == 30 - queued and stats["written"] == queued
    assert _stored_seqs(engine, "m-1", "uav-1") == list(range(40))
    with engine.connect() as conn:
        assert repo.telemetry_count_by_uav(conn, None) == {"uav-2": 10}
    assert _stored_seqs(engine, "m-1", "uav-3") == list(range(queued))


def test_a_batch_is_retried_after_a_transient_lock(
    db_url: str, make_state: StateFactory, write_lock: Callable[[], AbstractContextManager[None]], wait_for: Waiter
) -> None:
    engine = make_engine(db_url, lock_timeout_s=0.2)
    try:
        with TelemetryWriter(engine, max_delay_s=0.05, retry_backoff_s=1.0) as writer:
            with write_lock():
                for seq in range(50):
                    assert writer.offer(make_state("uav-1", seq), mission_id="m-1")
                assert wait_for(lambda: writer.stats()["write_errors"] >= 1)
            # Released during the backoff: the retry goes through.
            assert writer.flush(timeout=20)
            stats = writer.stats()
        assert stats["write_errors"] == 1
        assert stats["written"] == 50 and stats["dropped"] == 0
        assert _stored_seqs(engine, "m-1", "uav-1") == list(range(50))
    finally:
        engine.dispose()


def test_a_batch_failing_twice_is_dropped_and_the_writer_carries_on(
    db_url: str, make_state: StateFactory, write_lock: Callable[[], AbstractContextManager[None]], wait_for: Waiter
) -> None:
    engine = make_engine(db_url, lock_timeout_s=0.1)
    try:
        with TelemetryWriter(engine, max_delay_s=0.05, retry_backoff_s=0.05) as writer:
            with write_lock():
                for seq in range(20):
                    assert writer.offer(make_state("uav-1", seq), mission_id="m-1")
                assert wait_for(lambda: writer.stats()["dropped_write_failed"] == 20)
            for seq in range(20, 50):
                assert writer.offer(make_state("uav-1", seq), mission_id="m-1")
            assert writer.flush(timeout=20)
            assert writer.alive
            stats = writer.stats()
        assert stats["write_errors"] >= 2 and stats["write_errors"] % 2 == 0  # each failed batch: try + retry
        assert stats["dropped"] == stats["dropped_write_failed"] == 20
        assert stats["written"] == 30
        assert _stored_seqs(engine, "m-1", "uav-1") == list(range(20, 50))
    finally:
        engine.dispose()


def test_a_partial_batch_is_written_after_max_delay(engine: Engine, make_state: StateFactory, wait_for: Waiter) -> None:
    with TelemetryWriter(engine, batch_size=500, max_delay_s=0.1) as writer:
        for seq in range(3):
            writer.offer(make_state("uav-1", seq), mission_id="m-1")
        assert wait_for(lambda: writer.stats()["written"] == 3, timeout_s=5)
        stats = writer.stats()
    assert stats["batches"] == 1 and stats["last_batch_rows"] == 3


def test_flush_and_close_do_not_wait_for_max_delay(engine: Engine, make_state: StateFactory) -> None:
    writer = TelemetryWriter(engine, batch_size=1000, max_delay_s=30.0)
    try:
        for seq in range(7):
            writer.offer(make_state("uav-1", seq), mission_id="m-1")
        t0 = time.monotonic()
        assert writer.flush(timeout=10)
        assert time.monotonic() - t0 < 5
        assert writer.stats()["last_batch_rows"] == 7
        assert writer.flush(timeout=1)  # nothing pending: returns at once
        for seq in range(7, 107):
            writer.offer(make_state("uav-1", seq), mission_id="m-1")
        t0 = time.monotonic()
        assert writer.close(timeout=10)
        assert time.monotonic() - t0 < 5
    finally:
        writer.close()
    stats = writer.stats()
    assert stats["written"] == 107 and not writer.alive
    assert writer.offer(make_state("uav-1", 999), mission_id="m-1") is False
    assert writer.stats()["dropped_closed"] == 1 and writer.stats()["dropped"] == 1
    assert writer.close(timeout=1)  # idempotent
    assert _stored_seqs(engine, "m-1", "uav-1") == list(range(107))


def test_concurrent_producers_lose_nothing(engine: Engine, make_state: StateFactory) -> None:
    def produce(uav: str, writer: TelemetryWriter, out: list[bool]) -> None:
        out.extend(
            writer.offer(make_state(uav, seq), mission_id="m-1", received_ns=time.time_ns()) for seq in range(500)
        )

    with TelemetryWriter(engine, maxsize=10_000) as writer:
        outs: list[list[bool]] = [[] for _ in range(4)]
        threads = [threading.Thread(target=produce, args=(f"uav-{i}", writer, outs[i])) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert writer.flush(timeout=30)
        stats = writer.stats()
    assert all(all(o) and len(o) == 500 for o in outs)
    assert stats["written"] == 2000 and stats["dropped"] == 0
    with engine.connect() as conn:
        assert repo.telemetry_count_by_uav(conn, "m-1") == {f"uav-{i}": 500 for i in range(4)}


def test_a_sample_that_is_not_a_state_cannot_kill_the_writer(engine: Engine, make_state: StateFactory) -> None:
    with TelemetryWriter(engine, max_delay_s=0.05) as writer:
        assert writer.offer(object(), mission_id="m-1")  # type: ignore[arg-type]
        assert writer.flush(timeout=10)
        assert writer.alive
        for seq in range(5):
            writer.offer(make_state("uav-1", seq), mission_id="m-1")
        assert writer.flush(timeout=10)
        stats = writer.stats()
    assert stats["dropped_write_failed"] == 1 and stats["write_errors"] == 1
    assert stats["written"] == 5
    assert _stored_seqs(engine, "m-1", "uav-1") == list(range(5))
