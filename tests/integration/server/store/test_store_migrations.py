"""Alembic migrations create exactly the models' schema, on SQLite and PostgreSQL."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import BigInteger, Engine, MetaData, event, inspect

from protocol.presets import load_preset
from server.store import repo
from server.store.db import make_engine
from server.store.migrate import alembic_config, current_revision, head_revision, upgrade
from server.store.models import Base
from tests.integration.server.store.conftest import StateFactory

MODEL_TABLES = {"missions", "mission_uavs", "uavs", "telemetry", "events", "api_tokens"}


@contextmanager
def recorded_statements() -> Iterator[list[str]]:
    """Every SQL statement any engine runs inside the block."""
    seen: list[str] = []

    def record(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        seen.append(statement)

    event.listen(Engine, "before_cursor_execute", record)
    try:
        yield seen
    finally:
        event.remove(Engine, "before_cursor_execute", record)


def reflect(url: str) -> MetaData:
    engine = make_engine(url)
    try:
        md = MetaData()
        md.reflect(engine)
        return md
    finally:
        engine.dispose()


def test_models_declare_the_six_tables() -> None:
    assert set(Base.metadata.tables) == MODEL_TABLES


def test_upgrade_creates_exactly_the_models_tables_and_columns(empty_db_url: str) -> None:
    assert current_revision(empty_db_url) is None
    assert set(reflect(empty_db_url).tables) == set()

    upgrade(empty_db_url)

    reflected = reflect(empty_db_url)
    postgres = empty_db_url.startswith("postgresql")
    assert set(reflected.tables) == MODEL_TABLES | {"alembic_version"}
    for name, model in Base.metadata.tables.items():
        table = reflected.tables[name]
        assert [c.name for c in table.columns] == [c.name for c in model.columns], name
        for col in model.columns:
            got = table.c[col.name]
            where = f"{name}.{col.name}: {got.type!r} vs {col.type!r}"
            assert got.nullable == col.nullable, where
            assert got.primary_key == col.primary_key, where
            assert got.type._type_affinity is col.type._type_affinity, where
            assert getattr(got.type, "length", None) == getattr(col.type, "length", None), where
            if postgres and isinstance(col.type, BigInteger):
                assert isinstance(got.type, BigInteger), f"{where}: ns and ids need 64 bits"
        assert {ix.name for ix in table.indexes} == {ix.name for ix in model.indexes}, name
        assert {tuple(c.name for c in ix.columns) for ix in table.indexes} == {
            tuple(c.name for c in ix.columns) for ix in model.indexes
        }, name
    assert current_revision(empty_db_url) == head_revision()


def test_autogenerate_finds_no_difference_after_upgrade(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    finally:
        engine.dispose()
    assert diff == []


def test_foreign_key_and_checks_exist_in_the_migrated_schema(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        insp = inspect(engine)
        fks = insp.get_foreign_keys("mission_uavs")
        assert [(fk["referred_table"], fk["constrained_columns"], fk["options"].get("ondelete")) for fk in fks] == [
            ("missions", ["mission_id"], "CASCADE")
        ]
        checks = {c["name"] for c in insp.get_check_constraints("missions")}
        assert {"ck_missions_state", "ck_missions_architecture", "ck_missions_ordering"} <= checks
        assert insp.get_pk_constraint("mission_uavs")["constrained_columns"] == ["mission_id", "uav_id"]
    finally:
        engine.dispose()


def test_second_upgrade_is_a_no_op(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        with engine.begin() as conn:
            repo.create_mission(conn, load_preset("paper-4uav-ring"), mission_id="m-keep")
    finally:
        engine.dispose()

    with recorded_statements() as statements:
        upgrade(db_url)

    ddl = [s for s in statements if s.lstrip().split(None, 1)[0].upper() in {"CREATE", "ALTER", "DROP", "INSERT"}]
    assert ddl == []
    assert current_revision(db_url) == head_revision()
    engine = make_engine(db_url)
    try:
        with engine.connect() as conn:
            assert repo.get_mission(conn, "m-keep") is not None
    finally:
        engine.dispose()


def downgrade(url: str, revision: str) -> None:
    engine = make_engine(url)
    try:
        with engine.begin() as conn:
            cfg = alembic_config()
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, revision)
    finally:
        engine.dispose()


def test_downgrade_to_base_removes_every_table(db_url: str) -> None:
    downgrade(db_url, "base")
    assert set(reflect(db_url).tables) <= {"alembic_version"}
    assert current_revision(db_url) is None


def test_migrations_ship_with_the_package() -> None:
    from server.store.migrate import MIGRATIONS_DIR

    assert (MIGRATIONS_DIR / "env.py").is_file()
    assert (MIGRATIONS_DIR / "script.py.mako").is_file()
    assert [p.name[:4] for p in sorted((MIGRATIONS_DIR / "versions").glob("000*_*.py"))] == ["0001", "0002"]
    assert head_revision() == "0002"


def telemetry_indexes(url: str) -> dict[str, tuple[str, ...]]:
    engine = make_engine(url)
    try:
        return {ix["name"]: tuple(ix["column_names"]) for ix in inspect(engine).get_indexes("telemetry")}
    finally:
        engine.dispose()


def test_0002_reindexes_stored_telemetry_by_time_and_keeps_every_row(
    empty_db_url: str, make_state: StateFactory
) -> None:
    upgrade(empty_db_url, "0001")
    assert telemetry_indexes(empty_db_url) == {"ix_telemetry_mission_id_uav_id_t_s": ("mission_id", "uav_id", "t_s")}
    states = [make_state(f"uav-{u}", seq) for seq in range(5) for u in range(3)]
    engine = make_engine(empty_db_url)
    try:
        with engine.begin() as conn:
            repo.create_mission(conn, load_preset("paper-4uav-ring"), mission_id="m-old")
            repo.insert_telemetry(conn, [repo.telemetry_row(s, received_ns=7, mission_id="m-old") for s in states])
    finally:
        engine.dispose()

    upgrade(empty_db_url)

    assert current_revision(empty_db_url) == "0002"
    assert telemetry_indexes(empty_db_url) == {"ix_telemetry_mission_id_t_s_uav_id": ("mission_id", "t_s", "uav_id")}
    engine = make_engine(empty_db_url)
    try:
        with engine.connect() as conn:
            assert repo.telemetry_count_by_uav(conn, "m-old") == {"uav-0": 5, "uav-1": 5, "uav-2": 5}
            rows = repo.telemetry_rows(conn, "m-old", "uav-1", since_s=0.05, until_s=0.35)
            assert [(r.uav_id, r.seq) for r in rows] == [("uav-1", 1), ("uav-1", 2), ("uav-1", 3)]
    finally:
        engine.dispose()


def test_downgrade_from_0002_restores_the_uav_first_index(db_url: str) -> None:
    downgrade(db_url, "0001")
    assert current_revision(db_url) == "0001"
    assert telemetry_indexes(db_url) == {"ix_telemetry_mission_id_uav_id_t_s": ("mission_id", "uav_id", "t_s")}


@pytest.mark.parametrize("bad", ["mysql://u@h/db", "sqlite://", "postgresql+psycopg2://u@h/db"])
def test_upgrade_refuses_unsupported_urls(bad: str) -> None:
    with pytest.raises(ValueError, match="unsupported"):
        upgrade(bad)
