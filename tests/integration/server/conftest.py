"""Database fixtures for the ground-station integration tests (moved up from ``store/`` so the
API tests share them): every test asking for ``db_url`` (or ``engine``) runs against a fresh
SQLite file and a fresh PostgreSQL schema.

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
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine
from sqlalchemy.engine import make_url

from server.store.db import make_engine
from server.store.migrate import upgrade
from server.store.scratch import DEFAULT_ADMIN_URL, create_schema, postgres_unavailable, scratch_database

PG_ADMIN_URL = os.environ.get("SKYRING_TEST_POSTGRES_URL", DEFAULT_ADMIN_URL)
_schema_numbers = itertools.count()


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
