"""Missions and their UAV assignments through server.store.repo, on SQLite and PostgreSQL."""

from __future__ import annotations

import math
import threading
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.exc import IntegrityError

from protocol.mission import MissionSpec
from protocol.presets import load_preset
from server.store import repo
from server.store.db import session_factory
from server.store.errors import MissionExists, MissionNotFound, NotFound, VersionConflict
from server.store.records import MissionUavRecord


@pytest.fixture
def spec() -> MissionSpec:
    return load_preset("paper-4uav-ring")


def test_create_then_get_round_trips_the_spec(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        created = repo.create_mission(conn, spec, mission_id="m-ring", time_scale=20.0)
    with engine.connect() as conn:
        got = repo.get_mission(conn, "m-ring")
    assert got == created
    assert got is not None
    assert (got.state, got.version, got.t0_ns, got.time_scale) == ("draft", 1, None, 20.0)
    assert (got.name, got.architecture, got.ordering, got.target_id) == (spec.name, "ring", spec.ordering, "target-1")
    assert got.mission_spec() == spec
    assert got.created_at.tzinfo is UTC and got.updated_at == got.created_at
    assert abs(datetime.now(UTC) - got.created_at) < timedelta(minutes=1)


def test_generated_ids_follow_the_id_rule(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        a = repo.create_mission(conn, spec)
        b = repo.create_mission(conn, spec)
    assert a.id != b.id
    assert a.id.startswith("m-") and len(a.id) == 14


def test_duplicate_id_raises_mission_exists_and_keeps_the_first(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1", target_id="target-7")
    with pytest.raises(MissionExists, match="m-1") as err, engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
    assert isinstance(err.value.__cause__, IntegrityError)
    with engine.connect() as conn:
        got = repo.get_mission(conn, "m-1")
    assert got is not None and got.target_id == "target-7"


@pytest.mark.parametrize("bad", ["M-1", "m_1", "", "-m", "m/1"])
def test_bad_mission_ids_are_refused(engine: Engine, spec: MissionSpec, bad: str) -> None:
    with pytest.raises(ValueError, match="mission id"), engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id=bad)


@pytest.mark.parametrize("scale", [0.0, -1.0, 1001.0, math.nan, math.inf])
def test_bad_time_scale_is_refused(engine: Engine, spec: MissionSpec, scale: float) -> None:
    with pytest.raises(ValueError, match="time_scale"), engine.begin() as conn:
        repo.create_mission(conn, spec, time_scale=scale)


def test_list_orders_by_creation_and_filters_and_pages(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        ids = [repo.create_mission(conn, spec, mission_id=f"m-{i}").id for i in range(5)]
        repo.update_mission_state(conn, "m-3", "assigned", expected_version=1)
    with engine.connect() as conn:
        assert [m.id for m in repo.list_missions(conn)] == ids
        assert [m.id for m in repo.list_missions(conn, limit=2, offset=1)] == ids[1:3]
        assert [m.id for m in repo.list_missions(conn, state="assigned")] == ["m-3"]
        assert repo.list_missions(conn, state="running") == []
        with pytest.raises(ValueError, match="unknown mission state"):
            repo.list_missions(conn, state="flying")  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="limit"):
            repo.list_missions(conn, limit=0)


def test_update_state_bumps_version_and_sets_the_clock(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        created = repo.create_mission(conn, spec, mission_id="m-1")
        assigned = repo.update_mission_state(conn, "m-1", "assigned", expected_version=1)
        running = repo.update_mission_state(
            conn, "m-1", "running", expected_version=2, t0_ns=1_765_000_000_000_000_000, time_scale=10.0
        )
    assert (assigned.state, assigned.version) == ("assigned", 2)
    assert (running.state, running.version, running.t0_ns, running.time_scale) == (
        "running",
        3,
        1_765_000_000_000_000_000,
        10.0,
    )
    assert running.updated_at >= assigned.updated_at >= created.updated_at
    assert running.created_at == created.created_at
    with engine.connect() as conn:
        assert repo.get_mission(conn, "m-1") == running


def test_stale_version_raises_conflict_and_changes_nothing(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
        repo.update_mission_state(conn, "m-1", "assigned", expected_version=1)
    with pytest.raises(VersionConflict) as err, engine.begin() as conn:
        repo.update_mission_state(conn, "m-1", "aborted", expected_version=1)
    assert (err.value.expected, err.value.actual) == (1, 2)
    with engine.connect() as conn:
        got = repo.get_mission(conn, "m-1")
    assert got is not None and (got.state, got.version) == ("assigned", 2)


def test_unknown_mission_and_state_raise(engine: Engine, spec: MissionSpec) -> None:
    with pytest.raises(MissionNotFound) as err, engine.begin() as conn:
        repo.update_mission_state(conn, "m-nope", "running", expected_version=1)
    assert isinstance(err.value, NotFound) and isinstance(err.value, LookupError)
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
        with pytest.raises(ValueError, match="unknown mission state"):
            repo.update_mission_state(conn, "m-1", "flying", expected_version=1)  # type: ignore[arg-type]


def test_two_concurrent_updaters_from_one_version_one_wins(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
    barrier = threading.Barrier(2)
    outcomes: list[str] = []
    lock = threading.Lock()

    def update(state: str) -> None:
        barrier.wait()
        try:
            with engine.begin() as conn:
                repo.update_mission_state(conn, "m-1", state, expected_version=1)  # type: ignore[arg-type]
            result = f"won:{state}"
        except VersionConflict:
            result = "conflict"
        with lock:
            outcomes.append(result)

    threads = [threading.Thread(target=update, args=(s,)) for s in ("running", "aborted")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert sorted(o.split(":")[0] for o in outcomes) == ["conflict", "won"]
    winner = next(o.split(":")[1] for o in outcomes if o.startswith("won"))
    with engine.connect() as conn:
        got = repo.get_mission(conn, "m-1")
    assert got is not None and (got.state, got.version) == (winner, 2)


def test_sessions_work_like_connections(engine: Engine, spec: MissionSpec) -> None:
    sessions = session_factory(engine)
    with sessions.begin() as session:
        repo.create_mission(session, spec, mission_id="m-s")
        repo.update_mission_state(session, "m-s", "assigned", expected_version=1)
    with sessions() as session:
        got = repo.get_mission(session, "m-s")
    assert got is not None and got.version == 2


def _ring(spec: MissionSpec) -> list[MissionUavRecord]:
    ids = [u.id for u in spec.uavs]
    n = len(ids)
    return [
        MissionUavRecord(
            uav_id=ids[i],
            slot=i,
            neighbour_ids=(ids[i - 1], ids[(i + 1) % n]),
            spacing_rad=2 * math.pi / n,
            gap_prev_rad=2 * math.pi / n,
            gap_next_rad=2 * math.pi / n,
        )
        for i in range(n)
    ]


def test_replace_mission_uavs_replaces_the_whole_assignment(engine: Engine, spec: MissionSpec) -> None:
    ring = _ring(spec)
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
        stored = repo.replace_mission_uavs(conn, "m-1", list(reversed(ring)))
    assert [u.slot for u in stored] == [0, 1, 2, 3]
    assert all(u.assigned_at is not None and u.assigned_at.tzinfo is UTC for u in stored)
    with engine.connect() as conn:
        assert repo.list_mission_uavs(conn, "m-1") == ring
    # Re-plan after losing the last UAV: three left, the lost one kept as inactive.
    lost = ring[3]
    survivors = [u.uav_id for u in ring[:3]]
    replan = [
        MissionUavRecord(
            uav_id=survivors[i],
            slot=i,
            neighbour_ids=(survivors[i - 1], survivors[(i + 1) % 3]),
            spacing_rad=2 * math.pi / 3,
        )
        for i in range(3)
    ] + [MissionUavRecord(uav_id=lost.uav_id, slot=lost.slot, neighbour_ids=(), spacing_rad=math.pi / 2, active=False)]
    with engine.begin() as conn:
        repo.replace_mission_uavs(conn, "m-1", replan)
    with engine.connect() as conn:
        got = repo.list_mission_uavs(conn, "m-1")
    assert [(u.uav_id, u.slot, u.active) for u in got] == [(u.uav_id, u.slot, u.active) for u in replan]
    assert got[0].neighbour_ids == (survivors[2], survivors[1])
    assert got[0].gap_prev_rad is None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda r: [*r, r[0]], "appears twice"),
        (lambda r: [r[0], MissionUavRecord("uav-x", 0, (), 1.0)], "slot 0 is given to two active UAVs"),
        (lambda r: [MissionUavRecord("uav-x", 0, ("uav-x",), 1.0)], "itself"),
        (lambda r: [MissionUavRecord("UAV-X", 0, (), 1.0)], "uav id"),
        (lambda r: [MissionUavRecord("uav-x", -1, (), 1.0)], "slot must be >= 0"),
        (lambda r: [MissionUavRecord("uav-x", 0, (), 0.0)], "spacing_rad"),
    ],
)
def test_bad_assignments_are_refused(engine: Engine, spec: MissionSpec, change: object, message: str) -> None:
    ring = _ring(spec)
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
        repo.replace_mission_uavs(conn, "m-1", ring)
    with pytest.raises(ValueError, match=message), engine.begin() as conn:
        repo.replace_mission_uavs(conn, "m-1", change(ring))  # type: ignore[operator]
    with engine.connect() as conn:
        assert repo.list_mission_uavs(conn, "m-1") == ring


def test_assignment_of_unknown_mission_raises(engine: Engine, spec: MissionSpec) -> None:
    with pytest.raises(MissionNotFound), engine.begin() as conn:
        repo.replace_mission_uavs(conn, "m-nope", _ring(spec))


def test_delete_cascades_to_assignments_and_keeps_history(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
        repo.replace_mission_uavs(conn, "m-1", _ring(spec))
        repo.append_event(conn, "mission.created", mission_id="m-1")
    with pytest.raises(VersionConflict), engine.begin() as conn:
        repo.delete_mission(conn, "m-1", expected_version=5)
    with engine.begin() as conn:
        repo.delete_mission(conn, "m-1", expected_version=1)
    with engine.connect() as conn:
        assert repo.get_mission(conn, "m-1") is None
        # The cascade ran in the database (SQLite enforces foreign keys only when asked).
        n = conn.execute(text("SELECT count(*) FROM mission_uavs WHERE mission_id = 'm-1'")).scalar_one()
        assert n == 0
        assert [e.type for e in repo.list_events(conn, "m-1")] == ["mission.created"]
    with pytest.raises(MissionNotFound), engine.begin() as conn:
        repo.delete_mission(conn, "m-1")


def test_foreign_key_is_enforced(engine: Engine) -> None:
    with pytest.raises(IntegrityError), engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO mission_uavs (mission_id, uav_id, slot, neighbour_ids, spacing_rad, active, assigned_at)"
                " VALUES ('m-ghost', 'uav-1', 0, '[]', 1.0, true, CURRENT_TIMESTAMP)"
            )
        )


def test_check_constraint_rejects_unknown_state_in_sql(engine: Engine, spec: MissionSpec) -> None:
    with engine.begin() as conn:
        repo.create_mission(conn, spec, mission_id="m-1")
    with pytest.raises(IntegrityError), engine.begin() as conn:
        conn.execute(text("UPDATE missions SET state = 'flying' WHERE id = 'm-1'"))
