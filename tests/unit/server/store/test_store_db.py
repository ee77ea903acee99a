"""server.store.db: URL checks and the SQLite connection setup."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import text
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from server.store.db import make_engine, normalize_url, session_factory
from server.store.scratch import create_schema, postgres_unavailable, schema_url


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("sqlite:///var/skyring.db", "sqlite:///var/skyring.db"),
        ("sqlite+pysqlite:////tmp/x.db", "sqlite+pysqlite:////tmp/x.db"),
        ("postgresql://u@h:5432/db", "postgresql+psycopg://u@h:5432/db"),
        ("postgresql+psycopg://u:pw@h/db", "postgresql+psycopg://u:***@h/db"),
    ],
)
def test_supported_urls(url: str, expected: str) -> None:
    assert normalize_url(url).render_as_string(hide_password=True) == expected


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("mysql+pymysql://u@h/db", "unsupported database URL scheme 'mysql\\+pymysql'"),
        ("postgresql+psycopg2://u@h/db", "unsupported database URL scheme 'postgresql\\+psycopg2'"),
        ("postgresql+asyncpg://u@h/db", "unsupported database URL scheme"),
        ("sqlite://", "needs a database file"),
        ("sqlite:///:memory:", "needs a database file"),
        ("sqlite:///file:x.db?mode=memory&uri=true", "needs a database file"),
        ("not a url", "not a database URL"),
    ],
)
def test_unsupported_urls_are_refused_with_the_reason(url: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_engine(url)


def test_sqlite_creates_the_parent_directory(tmp_path: Path) -> None:
    db = tmp_path / "a" / "b" / "store.db"
    engine = make_engine(f"sqlite:///{db}")
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    finally:
        engine.dispose()
    assert db.is_file()


def test_every_sqlite_connection_gets_wal_normal_sync_foreign_keys(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}", lock_timeout_s=0.25)
    try:
        with engine.connect() as a, engine.connect() as b:  # two pooled connections
            for conn in (a, b):
                assert conn.exec_driver_sql("PRAGMA journal_mode").scalar_one() == "wal"
                assert conn.exec_driver_sql("PRAGMA synchronous").scalar_one() == 1  # NORMAL
                assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar_one() == 1
                assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar_one() == 250
    finally:
        engine.dispose()
    assert (tmp_path / "x.db-wal").exists() or (tmp_path / "x.db").exists()


def test_default_busy_timeout_is_five_seconds(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar_one() == 5000
    finally:
        engine.dispose()


def test_sqlite_transactions_are_real_ones(tmp_path: Path) -> None:
    """pysqlite alone would run the CREATE outside any transaction; here the rollback undoes it."""
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    try:
        with engine.connect() as conn:
            conn.exec_driver_sql("CREATE TABLE t (x INTEGER)")
            conn.exec_driver_sql("INSERT INTO t VALUES (1)")
            conn.rollback()
        with engine.connect() as conn, pytest.raises(OperationalError, match="no such table"):
            conn.exec_driver_sql("SELECT * FROM t")
    finally:
        engine.dispose()


def test_session_factory_keeps_objects_readable_after_commit(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    try:
        sessions = session_factory(engine)
        with sessions() as session:
            assert isinstance(session, Session)
            assert session.execute(text("SELECT 41 + 1")).scalar_one() == 42
        assert sessions.kw["expire_on_commit"] is False
    finally:
        engine.dispose()


@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_lock_timeout_must_be_positive(tmp_path: Path, bad: float) -> None:
    with pytest.raises(ValueError, match="lock_timeout_s"):
        make_engine(f"sqlite:///{tmp_path / 'x.db'}", lock_timeout_s=bad)


def test_unreachable_postgres_is_reported_not_raised() -> None:
    reason = postgres_unavailable("postgresql+psycopg://postgres@127.0.0.1:1/test", timeout_s=1)
    assert reason is not None and "OperationalError" in reason


def test_schema_urls_select_the_search_path() -> None:
    url = schema_url("postgresql+psycopg://postgres@127.0.0.1:5432/x", "run_1")
    assert url == "postgresql+psycopg://postgres@127.0.0.1:5432/x?options=-csearch_path%3Drun_1"
    for bad in ("Run1", "1run", "a;drop", "a-b", ""):
        with pytest.raises(ValueError, match="must match"):
            schema_url("postgresql+psycopg://postgres@127.0.0.1/x", bad)
    with pytest.raises(ValueError, match="must match"):
        create_schema("postgresql+psycopg://postgres@127.0.0.1:1/x", 'x"; DROP TABLE y; --')
