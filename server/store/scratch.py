"""Throwaway PostgreSQL databases and schemas, for tests and benchmarks.

``scratch_database(admin_url)`` creates a database with a random name
(``skyring_test_<12 hex>``) through an autocommit connection to ``admin_url`` and drops it
(``WITH (FORCE)``, closing leftover connections) on exit, so concurrent runs never share
tables. ``create_schema(url, name)`` adds a schema to such a database and returns a URL whose
connections use it first (libpq ``options=-csearch_path=<name>``): every table, index and
Alembic's version table then live in that schema, so each test can start from nothing
without paying for a database of its own.
"""

from __future__ import annotations

import re
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Final

from sqlalchemy import create_engine, text
from sqlalchemy.engine import URL
from sqlalchemy.exc import DBAPIError, SQLAlchemyError
from sqlalchemy.pool import NullPool

from server.store.db import normalize_url

__all__ = [
    "DEFAULT_ADMIN_URL",
    "create_schema",
    "postgres_unavailable",
    "schema_url",
    "scratch_database",
]

DEFAULT_ADMIN_URL: Final = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
"""A database to connect to while creating and dropping scratch databases."""
_NAME_RE: Final = re.compile(r"\A[a-z_][a-z0-9_]{0,62}\Z")


def _checked_name(name: str) -> str:
    if not _NAME_RE.match(name):
        raise ValueError(f"database/schema name {name!r} must match {_NAME_RE.pattern}")
    return name


def _render(url: URL) -> str:
    return url.render_as_string(hide_password=False)


def postgres_unavailable(admin_url: str = DEFAULT_ADMIN_URL, *, timeout_s: int = 3) -> str | None:
    """None if ``admin_url`` accepts a connection within ``timeout_s``, else the reason."""
    engine = create_engine(normalize_url(admin_url), poolclass=NullPool, connect_args={"connect_timeout": timeout_s})
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except DBAPIError as e:
        cause: BaseException = e.orig if e.orig is not None else e
        return f"{type(cause).__name__}: {str(cause).strip().splitlines()[0]}"
    except SQLAlchemyError as e:
        return f"{type(e).__name__}: {e}"
    finally:
        engine.dispose()
    return None


@contextmanager
def scratch_database(admin_url: str = DEFAULT_ADMIN_URL, *, prefix: str = "skyring_test") -> Iterator[str]:
    """Create a fresh database, yield its URL, drop it on exit."""
    base = normalize_url(admin_url)
    name = _checked_name(f"{prefix}_{secrets.token_hex(6)}")
    admin = create_engine(base, poolclass=NullPool, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.exec_driver_sql(f'CREATE DATABASE "{name}"')
        try:
            yield _render(base.set(database=name))
        finally:
            with admin.connect() as conn:
                conn.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
    finally:
        admin.dispose()


def schema_url(database_url: str, schema: str) -> str:
    """``database_url`` with its connections' ``search_path`` set to ``schema``."""
    url = normalize_url(database_url)
    return _render(url.update_query_dict({"options": f"-csearch_path={_checked_name(schema)}"}))


def create_schema(database_url: str, schema: str) -> str:
    """Create ``schema`` in the database and return :func:`schema_url` for it."""
    name = _checked_name(schema)
    engine = create_engine(normalize_url(database_url), poolclass=NullPool)
    try:
        with engine.begin() as conn:
            conn.exec_driver_sql(f'CREATE SCHEMA "{name}"')
    finally:
        engine.dispose()
    return schema_url(database_url, schema)
