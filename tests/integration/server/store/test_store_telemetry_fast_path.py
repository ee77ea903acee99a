"""The telemetry insert fast path (``repo.telemetry_values`` + ``repo.insert_telemetry_values``,
used by the writer) stores exactly what the Core path (``telemetry_row`` + ``insert_telemetry``)
stores, on SQLite and PostgreSQL, for every batch size around SQLite's multi-row chunks."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import pytest
from sqlalchemy import Engine, event

from protocol.messages import UavState
from server.store import repo

StateFactory = Callable[..., UavState]


def _states(make_state: StateFactory, n: int) -> list[UavState]:
    odd: dict[str, object] = {"range_m": None, "bearing_rad": None, "slot": None, "degraded": True, "mode": "hold"}
    return [make_state(f"uav-{i % 7}", i, **(odd if i % 3 == 0 else {})) for i in range(n)]


def _stored(engine: Engine, mission_id: str) -> list[tuple[object, ...]]:
    with engine.connect() as conn:
        return [dataclasses.astuple(s) for s in repo.telemetry_rows(conn, mission_id)]


def test_values_are_the_row_in_column_order(make_state: StateFactory) -> None:
    state = make_state("uav-1", 3, slot=None, degraded=True)
    row = repo.telemetry_row(state, received_ns=99, mission_id="m-1")
    values = repo.telemetry_values(state, received_ns=99, mission_id="m-1")
    assert values == tuple(row[c] for c in repo.TELEMETRY_COLUMNS)


@pytest.mark.parametrize("n", [1, 2, 255, 256, 257, 600])
def test_fast_path_stores_what_the_core_path_stores(engine: Engine, make_state: StateFactory, n: int) -> None:
    states = _states(make_state, n)
    with engine.begin() as conn:
        assert repo.insert_telemetry(conn, [repo.telemetry_row(s, received_ns=10**18 + s.seq, mission_id="core")
                                            for s in states]) == n  # fmt: skip
        fast = [repo.telemetry_values(s, received_ns=10**18 + s.seq, mission_id="fast") for s in states]
        assert repo.insert_telemetry_values(conn, fast) == n
    core_rows, fast_rows = _stored(engine, "core"), _stored(engine, "fast")
    assert len(fast_rows) == n
    mission_col = repo.TELEMETRY_COLUMNS.index("mission_id")
    strip = [tuple(v for i, v in enumerate(r) if i != mission_col) for r in core_rows]
    assert strip == [tuple(v for i, v in enumerate(r) if i != mission_col) for r in fast_rows]
    assert all(r[mission_col] == "fast" for r in fast_rows)


def test_fast_path_inserts_nothing_for_no_rows(engine: Engine) -> None:
    with engine.begin() as conn:
        assert repo.insert_telemetry_values(conn, []) == 0
    assert _stored(engine, "m-1") == []


def test_sqlite_uses_few_multi_row_statements(engine: Engine, make_state: StateFactory) -> None:
    if engine.dialect.name != "sqlite":
        pytest.skip("SQLite only: PostgreSQL streams the rows with COPY")
    statements: list[str] = []

    def on_execute(_conn: object, _cursor: object, statement: str, *_: object) -> None:
        if statement.startswith("INSERT INTO telemetry"):
            statements.append(statement)

    event.listen(engine, "before_cursor_execute", on_execute)
    try:
        with engine.begin() as conn:
            repo.insert_telemetry_values(conn, [repo.telemetry_values(s, received_ns=1, mission_id="m-1")
                                                for s in _states(make_state, 600)])  # fmt: skip
    finally:
        event.remove(engine, "before_cursor_execute", on_execute)
    # 600 = 256 + 256 + 64 + 16 + 8: five statements, not 600 steps
    assert [s.count("(?") for s in statements] == [256, 256, 64, 16, 8]


def test_a_bad_row_stores_nothing_of_its_transaction_and_the_store_goes_on(
    engine: Engine, make_state: StateFactory
) -> None:
    good = [repo.telemetry_values(s, received_ns=1, mission_id="m-1") for s in _states(make_state, 300)]
    bad = list(good[150])
    bad[repo.TELEMETRY_COLUMNS.index("uav_id")] = None  # NOT NULL on both backends
    with pytest.raises(Exception, match=r"(?i)not.null"), engine.begin() as conn:
        repo.insert_telemetry_values(conn, good[:100])
        repo.insert_telemetry_values(conn, [*good[100:150], tuple(bad), *good[151:]])
    assert _stored(engine, "m-1") == []
    with engine.begin() as conn:  # the pool's connection is usable again
        assert repo.insert_telemetry_values(conn, good) == 300
    assert len(_stored(engine, "m-1")) == 300
