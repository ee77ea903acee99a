"""Telemetry queries (filters, decimation, counts, seq coverage) on SQLite and PostgreSQL."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable

import pytest
from sqlalchemy import Engine

from protocol.messages import UavState
from server.store import repo
from server.store.decimate import decimated_indices
from server.store.records import TelemetrySample

StateFactory = Callable[..., UavState]


def _store(engine: Engine, make_state: StateFactory, counts: dict[str, int], mission_id: str | None = "m-1") -> None:
    rows = [
        repo.telemetry_row(make_state(uav, seq, mission_id=mission_id), received_ns=10**18 + seq, mission_id=mission_id)
        for uav, n in counts.items()
        for seq in range(n)
    ]
    with engine.begin() as conn:
        assert repo.insert_telemetry(conn, rows) == len(rows)


def _by_uav(samples: list[TelemetrySample]) -> dict[str, list[TelemetrySample]]:
    out: dict[str, list[TelemetrySample]] = defaultdict(list)
    for s in samples:
        out[s.uav_id].append(s)
    return dict(out)


def test_rows_round_trip_every_field(engine: Engine, make_state: StateFactory) -> None:
    state = make_state("uav-1", 7, range_m=None, bearing_rad=None, slot=None, degraded=True, mode="hold")
    with engine.begin() as conn:
        repo.insert_telemetry(conn, [repo.telemetry_row(state, received_ns=123, mission_id="m-1")])
    with engine.connect() as conn:
        (got,) = repo.telemetry_rows(conn, "m-1")
    for name in repo.TELEMETRY_COLUMNS:
        if name == "received_ns":
            assert got.received_ns == 123
        elif name == "mission_id":
            assert got.mission_id == "m-1"
        else:
            assert getattr(got, name) == getattr(state, name), name
    assert got.degraded is True


def test_rows_are_ordered_and_filtered(engine: Engine, make_state: StateFactory) -> None:
    _store(engine, make_state, {"uav-2": 30, "uav-1": 30})
    _store(engine, make_state, {"uav-1": 5}, mission_id="m-2")
    _store(engine, make_state, {"uav-1": 3}, mission_id=None)
    with engine.connect() as conn:
        every = repo.telemetry_rows(conn, "m-1")
        one = repo.telemetry_rows(conn, "m-1", uav_id="uav-2", since_s=1.0, until_s=2.0)
        unassigned = repo.telemetry_rows(conn, None)
    assert [(s.uav_id, s.seq) for s in every] == [(u, q) for u in ("uav-1", "uav-2") for q in range(30)]
    assert [s.seq for s in one] == list(range(10, 21))  # t_s = seq / 10, both ends inclusive
    assert all(s.uav_id == "uav-2" for s in one)
    assert [s.seq for s in unassigned] == [0, 1, 2] and all(s.mission_id is None for s in unassigned)


@pytest.mark.parametrize("max_points", [2, 3, 7, 50, 1000])
def test_decimation_keeps_first_last_and_at_most_max_points(
    engine: Engine, make_state: StateFactory, max_points: int
) -> None:
    counts = {"uav-a": 101, "uav-b": 37, "uav-c": 3, "uav-d": 1}
    _store(engine, make_state, counts)
    with engine.connect() as conn:
        got = _by_uav(repo.telemetry_rows(conn, "m-1", max_points=max_points))
    assert set(got) == set(counts)
    for uav, n in counts.items():
        seqs = [s.seq for s in got[uav]]
        assert len(seqs) <= max_points
        assert seqs[0] == 0 and seqs[-1] == n - 1
        assert seqs == decimated_indices(n, max_points), uav  # the documented rule, exactly
        if n <= max_points:
            assert seqs == list(range(n))


def test_decimation_applies_within_the_time_window(engine: Engine, make_state: StateFactory) -> None:
    _store(engine, make_state, {"uav-1": 200})
    with engine.connect() as conn:
        got = repo.telemetry_rows(conn, "m-1", since_s=5.0, until_s=15.0, max_points=11)
    seqs = [s.seq for s in got]
    assert seqs == list(range(50, 151, 10))


def test_decimation_orders_by_time_not_insertion(engine: Engine, make_state: StateFactory) -> None:
    rows = [repo.telemetry_row(make_state("uav-1", seq), received_ns=1, mission_id="m-1") for seq in (5, 0, 9, 3, 7, 1)]
    with engine.begin() as conn:
        repo.insert_telemetry(conn, rows)
    with engine.connect() as conn:
        assert [s.seq for s in repo.telemetry_rows(conn, "m-1")] == [0, 1, 3, 5, 7, 9]
        assert [s.seq for s in repo.telemetry_rows(conn, "m-1", max_points=2)] == [0, 9]
        assert [s.seq for s in repo.telemetry_rows(conn, "m-1", max_points=3)] == [0, 5, 9]  # positions 0, 3, 5


@pytest.mark.parametrize("bad", [0, 1, -5])
def test_decimation_needs_room_for_first_and_last(engine: Engine, bad: int) -> None:
    with pytest.raises(ValueError, match="max_points"), engine.connect() as conn:
        repo.telemetry_rows(conn, "m-1", max_points=bad)


def test_counts_and_coverage_see_duplicates_and_gaps(engine: Engine, make_state: StateFactory) -> None:
    _store(engine, make_state, {"uav-1": 10, "uav-2": 4})
    extra = [make_state("uav-2", 3), make_state("uav-2", 6)]  # a duplicate of seq 3, and a gap (4, 5 missing)
    with engine.begin() as conn:
        repo.insert_telemetry(conn, [repo.telemetry_row(s, received_ns=1, mission_id="m-1") for s in extra])
    with engine.connect() as conn:
        counts = repo.telemetry_count_by_uav(conn, "m-1")
        full = repo.seq_coverage(conn, "m-1", "uav-1")
        gappy = repo.seq_coverage(conn, "m-1", "uav-2")
        none = repo.seq_coverage(conn, "m-1", "uav-9")
    assert counts == {"uav-1": 10, "uav-2": 6}
    assert full == (0, 9, 10, 10) and full.complete
    lo, hi, n = gappy[:3]
    assert (lo, hi, n, gappy.distinct) == (0, 6, 6, 5) and not gappy.complete
    assert none == (None, None, 0, 0) and not none.complete


def test_newest_seqs_are_those_last_inserted_per_uav_within_the_bound(engine: Engine, make_state: StateFactory) -> None:
    with engine.connect() as conn:
        assert repo.newest_seqs(conn) == {}  # nothing stored: no baseline
    inserted = [("uav-1", 5000), ("uav-2", 7), ("uav-1", 5001), ("uav-3", 40), ("uav-1", 0), ("uav-2", 8)]
    with engine.begin() as conn:  # uav-1's agent restarted its numbering (5001 -> 0): the newest row wins
        repo.insert_telemetry(conn, [repo.telemetry_row(make_state(u, s), received_ns=1, mission_id="m-1")
                                     for u, s in inserted])  # fmt: skip
    with engine.connect() as conn:
        assert repo.newest_seqs(conn) == {"uav-1": 0, "uav-2": 8, "uav-3": 40}
        assert repo.newest_seqs(conn, rows=3) == {"uav-1": 0, "uav-2": 8, "uav-3": 40}
        assert repo.newest_seqs(conn, rows=2) == {"uav-1": 0, "uav-2": 8}  # uav-3 is 3 rows back
        with pytest.raises(ValueError, match="rows"):
            repo.newest_seqs(conn, rows=0)
