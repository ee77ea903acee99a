"""Telemetry ingest: seq gap counting (SeqCounter, seeded from the store: stored_seqs), live buffer
(LiveBuffer), hand-over to a real writer on a real SQLite file (store), and the counters of that
path (ingest_report)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from protocol import MalformedCounter, UavState
from server.ingest.states import LiveBuffer, SeqCounter, ingest_report, state_sample, store, stored_seqs
from server.store import TelemetryWriter, make_engine, repo

StateFactory = Callable[..., UavState]


def test_every_sample_is_stored_and_gaps_are_counted_from_seq(
    writer: TelemetryWriter, make_state: StateFactory
) -> None:
    counter = SeqCounter()
    # uav-1 sends seq 0..9 but 3, 4 and 7 are lost on the way; uav-2 sends 0..4 with a duplicate of 2
    for seq in [0, 1, 2, 5, 6, 8, 9]:
        store([make_state("uav-1", seq=seq, mission_id="m1", mode="tracking")], counter, writer)
    for seq in [0, 1, 2, 2, 3, 4]:
        store([make_state("uav-2", seq=seq)], counter, writer)
    c = counter.counters()
    assert c == {"received": 13, "gaps": 3, "out_of_order": 1, "uavs": 2}
    assert writer.flush(timeout=10)
    with writer._engine.connect() as conn:
        assert repo.telemetry_count_by_uav(conn, "m1") == {"uav-1": 7}
        assert repo.telemetry_count_by_uav(conn, None) == {"uav-2": 6}
        cov = repo.seq_coverage(conn, None, "uav-2")
    assert (cov.min_seq, cov.max_seq, cov.rows, cov.distinct) == (0, 4, 6, 5)


def test_an_agent_restart_resets_the_seq_baseline(make_state: StateFactory) -> None:
    counter = SeqCounter()
    for seq in range(2000, 2005):
        counter.on_state(make_state("uav-1", seq=seq))
    for seq in range(3):  # the agent restarted: numbering from 0 again
        counter.on_state(make_state("uav-1", seq=seq))
    c = counter.counters()
    assert c["gaps"] == 0
    assert c["out_of_order"] == 1  # only the first sample after the restart


def test_a_seq_slightly_below_the_previous_is_out_of_order_not_a_restart(make_state: StateFactory) -> None:
    counter = SeqCounter()
    for seq in (2000, 1500, 2001, 2003):  # 1500: 500 back, a late duplicate, not a restart
        counter.on_state(make_state("uav-1", seq=seq))
    assert counter.counters() == {"received": 4, "gaps": 1, "out_of_order": 1, "uavs": 1}


def test_live_buffer_keeps_the_newest_sample_per_uav_of_each_mission(make_state: StateFactory) -> None:
    live = LiveBuffer()
    for seq in range(3):
        live.on_state(make_state("uav-1", seq=seq, mission_id="m1", mode="tracking", x_m=100.0 + seq))
        live.on_state(make_state("uav-2", seq=seq, mission_id="m2", mode="tracking"))
        live.on_state(make_state("uav-3", seq=seq))  # no mission: not live
    taken = live.take()
    assert sorted(taken) == ["m1", "m2"]
    assert [s.seq for s in taken["m1"]] == [2]
    assert taken["m1"][0].x_m == 102.0
    assert live.take() == {}


def test_state_sample_is_the_wire_fields(make_state: StateFactory) -> None:
    st = make_state("uav-1", seq=7, mission_id="m1", mode="tracking", range_m=300.0, bearing_rad=1.0)
    sample = state_sample(st)
    assert sample["uav_id"] == "uav-1" and sample["seq"] == 7 and sample["range_m"] == 300.0
    assert {"x_m", "y_m", "heading_rad", "airspeed_mps", "t_s", "mode", "mission_id"} <= set(sample)


def test_a_batch_is_counted_buffered_and_stored_like_single_samples(
    writer: TelemetryWriter, make_state: StateFactory
) -> None:
    counter = SeqCounter()
    live = LiveBuffer()
    batch = [make_state("uav-1", seq=s, mission_id="m1", mode="tracking") for s in (0, 1, 4, 3)]
    batch.append(make_state("uav-2", seq=0))
    store(batch, counter, writer)
    live.on_states(batch)
    assert counter.counters() == {"received": 5, "gaps": 2, "out_of_order": 1, "uavs": 2}
    taken = live.take()
    assert list(taken) == ["m1"] and [s.seq for s in taken["m1"]] == [3]  # the last one received
    assert writer.flush(timeout=10)
    with writer._engine.connect() as conn:
        assert repo.telemetry_count_by_uav(conn, "m1") == {"uav-1": 4}
        assert repo.telemetry_count_by_uav(conn, None) == {"uav-2": 1}


def test_the_ingest_report_counts_malformed_payloads_as_received_not_decoded(
    writer: TelemetryWriter, make_state: StateFactory
) -> None:
    counter = SeqCounter()
    malformed = MalformedCounter()
    store([make_state("uav-1", seq=s) for s in (0, 2)], counter, writer)
    malformed.record("skyring/uav/uav-1/state", "not JSON")
    assert writer.flush(timeout=10)
    report = ingest_report(counter, malformed, writer)
    assert {k: report[k] for k in ("received", "decoded", "malformed", "gaps", "out_of_order", "uavs")} == {
        "received": 3, "decoded": 2, "malformed": 1, "gaps": 1, "out_of_order": 0, "uavs": 1,
    }  # fmt: skip
    assert (
        report["written"] == 2 and report["dropped"] == 0 and report["queue_maxsize"] == writer.stats()["queue_maxsize"]
    )


def test_a_counter_seeded_from_the_store_counts_the_samples_a_restart_missed(
    writer: TelemetryWriter, make_state: StateFactory
) -> None:
    first = SeqCounter()  # the ingest before a kill: uav-1 stored up to seq 9, uav-2 up to 4
    store([make_state("uav-1", seq=s) for s in range(10)] + [make_state("uav-2", seq=s) for s in range(5)],
          first, writer)  # fmt: skip
    assert writer.flush(timeout=10)
    seeds = stored_seqs(writer._engine)
    assert seeds == {"uav-1": 9, "uav-2": 4}
    after = SeqCounter(last_seq=seeds)  # the restarted ingest
    assert after.counters() == {"received": 0, "gaps": 0, "out_of_order": 0, "uavs": 0}
    # uav-1 sent 10..14 while nobody stored; uav-2 goes on at once; uav-3 is new (no baseline: no gap)
    after.on_states([make_state("uav-1", seq=15), make_state("uav-2", seq=5), make_state("uav-3", seq=30)])
    assert after.counters() == {"received": 3, "gaps": 5, "out_of_order": 0, "uavs": 3}
    unseeded = SeqCounter()  # what a restart counted before: the 5 samples went unnoticed
    unseeded.on_states([make_state("uav-1", seq=15)])
    assert unseeded.counters()["gaps"] == 0


def test_a_store_that_cannot_answer_seeds_nothing_and_the_ingest_still_starts(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'no-tables.db'}")  # never migrated: no telemetry table
    try:
        assert stored_seqs(engine) == {}
    finally:
        engine.dispose()
