"""One store test suite, two databases: every test asking for ``db_url`` (or ``engine``) runs
against a fresh SQLite file and a fresh PostgreSQL schema.

PostgreSQL isolation: one scratch database per test session (``skyring_test_<random>``,
created through an autocommit connection to ``SKYRING_TEST_POSTGRES_URL``, default
``postgresql+psycopg://postgres@127.0.0.1:5432/test``, and dropped at the end), and in it one
schema per test, selected by ``search_path`` in the URL (so Alembic, the repository and the
writer all use it). Concurrent runs each have their own database.

If PostgreSQL cannot be reached, its parameter is skipped with the reason, or fails when
``SKYRING_REQUIRE_POSTGRES=1`` (CI).
"""

from __future__ import annotations

import itertools
import math
import os
import re
import sqlite3
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

import pytest
from sqlalchemy import Engine, create_engine
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

from protocol.messages import UavState
from server.store.db import make_engine
from server.store.migrate import upgrade
from server.store.scratch import DEFAULT_ADMIN_URL, create_schema, postgres_unavailable, scratch_database

PG_ADMIN_URL = os.environ.get("SKYRING_TEST_POSTGRES_URL", DEFAULT_ADMIN_URL)
_schema_numbers = itertools.count()

StateFactory = Callable[..., UavState]


@pytest.fixture(scope="session")
def pg_database() -> Iterator[str]:
    """URL of this session's scratch PostgreSQL database."""
    reason = postgres_unavailable(PG_ADMIN_URL)
    if reason is not None:
        where = make_url(PG_ADMIN_URL).render_as_string(hide_password=True)
        if os.environ.get("SKYRING_REQUIRE_POSTGRES") == "1":
            pytest.fail(f"SKYRING_REQUIRE_POSTGRES=1 but PostgreSQL at {where} is unreachable: {reason}")
        pytest.skip(f"PostgreSQL at {where} unreachable ({reason}); set SKYRING_REQUIRE_POSTGRES=1 to fail instead")
    with scratch_database(PG_ADMIN_URL) as url:
        yield url


@pytest.fixture(params=["sqlite", "postgresql"])
def empty_db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A database with no tables: a new SQLite file, or a new schema in the scratch database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'store' / 'skyring.db'}"
    database_url: str = request.getfixturevalue("pg_database")
    readable = re.sub(r"[^a-z0-9_]", "_", request.node.name.lower())[:40]
    return create_schema(database_url, f"t{next(_schema_numbers)}_{readable}")


@pytest.fixture
def db_url(empty_db_url: str) -> str:
    """A migrated, empty database."""
    upgrade(empty_db_url)
    return empty_db_url


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    e = make_engine(db_url)
    yield e
    e.dispose()


@pytest.fixture
def make_state() -> StateFactory:
    """UavState factory: ``make_state(uav_id, seq, t_s=seq/10, **overrides)``."""

    def make(uav_id: str, seq: int, t_s: float | None = None, **overrides: object) -> UavState:
        t = seq * 0.1 if t_s is None else t_s
        fields: dict[str, object] = {
            "uav_id": uav_id,
            "seq": seq,
            "t_s": t,
            "stamp_ns": 1_765_000_000_000_000_000 + seq * 100_000_000,
            "x_m": 300.0 * math.cos(0.05 * t),
            "y_m": 300.0 * math.sin(0.05 * t),
            "z_m": 120.0,
            "heading_rad": 0.05 * t + math.pi / 2,
            "airspeed_mps": 20.0,
            "turn_rate_radps": 0.0667,
            "vx_mps": -15.0,
            "vy_mps": 13.2,
            "mode": "tracking",
            "mission_id": "m-1",
            "slot": 0,
            "degraded": False,
            "estimate_x_mps": 0.5,
            "estimate_y_mps": -0.25,
            "range_m": 300.0,
            "bearing_rad": 0.05 * t,
        }
        fields.update(overrides)
        return UavState(**fields)  # type: ignore[arg-type]

    return make


@pytest.fixture
def write_lock(db_url: str) -> Callable[[], AbstractContextManager[None]]:
    """``with write_lock(): ...`` holds a lock that blocks inserts into ``telemetry`` from any
    other connection: SQLite's write lock (BEGIN IMMEDIATE), PostgreSQL's SHARE table lock."""

    @contextmanager
    def hold() -> Iterator[None]:
        url = make_url(db_url)
        if url.get_backend_name() == "sqlite":
            raw = sqlite3.connect(url.database or "", isolation_level=None, check_same_thread=False)
            try:
                raw.execute("BEGIN IMMEDIATE")
                yield
                raw.execute("ROLLBACK")
            finally:
                raw.close()
            return
        locker = create_engine(url, poolclass=NullPool)
        try:
            with locker.connect() as conn:
                conn.exec_driver_sql("LOCK TABLE telemetry IN SHARE MODE")
                yield
                conn.rollback()
        finally:
            locker.dispose()

    return hold


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Poll ``predicate`` every 5 ms until it holds or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.fixture
def wait_for() -> Callable[..., bool]:
    """The :func:`wait_until` poller, as a fixture."""
    return wait_until
