"""Engines and sessions for the store: SQLite files (the default) and PostgreSQL.

``make_engine(url)`` accepts

- ``sqlite:///relative/path.db`` or ``sqlite:////absolute/path.db`` (``sqlite+pysqlite`` too):
  the parent directory is created; every connection gets ``journal_mode=WAL``,
  ``synchronous=NORMAL``, ``foreign_keys=ON`` and a busy timeout. SQLAlchemy's transactions
  are made real SQLite transactions (``BEGIN`` is emitted when SQLAlchemy begins one, rather
  than pysqlite's implicit ``BEGIN`` before the first write), so a read-then-write
  transaction, a migration or a telemetry batch is atomic.
- ``postgresql+psycopg://user@host:port/db`` (``postgresql://`` is taken as psycopg 3): a
  schema other than ``public`` is chosen with libpq's ``options``, e.g.
  ``?options=-csearch_path%3Dskyring``; Alembic and every query then use it. Pooled
  connections are pinged when checked out (``pool_pre_ping``), so those left stale by a server
  restart are replaced rather than failing the next transaction, and a connection attempt gives
  up after :data:`DEFAULT_PG_CONNECT_TIMEOUT_S` unless the URL sets ``connect_timeout``.

Anything else (in-memory SQLite, other drivers or databases) is refused with a
:class:`ValueError` that says what is supported. JSON columns are serialised with
``allow_nan=False``: NaN or infinity in a JSON value is an error on both backends.

:func:`is_unavailable` tells an error that means "the database cannot be reached now" (refused
or lost connection, server shutting down or starting up, file unreadable) from one that means
"this statement failed" (a lock timeout, a constraint, bad data): the telemetry writer retries
the first kind for as long as its queue has room (:mod:`server.store.writer`).
"""

from __future__ import annotations

import functools
import json
import sqlite3
from pathlib import Path
from typing import Any, Final

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session, sessionmaker

__all__ = [
    "DEFAULT_PG_CONNECT_TIMEOUT_S",
    "DEFAULT_SQLITE_BUSY_TIMEOUT_S",
    "SUPPORTED_SCHEMES",
    "WRITE_OPTION",
    "is_unavailable",
    "make_engine",
    "normalize_url",
    "session_factory",
    "writes",
]

SUPPORTED_SCHEMES: Final = ("sqlite", "sqlite+pysqlite", "postgresql", "postgresql+psycopg")
DEFAULT_SQLITE_BUSY_TIMEOUT_S: Final = 5.0
"""How long an SQLite connection waits for another writer's lock before failing (s)."""
DEFAULT_PG_CONNECT_TIMEOUT_S: Final = 10
"""How long a PostgreSQL connection attempt may take before failing (s; libpq waits forever by
default, which would keep the telemetry writer from ever retrying an unreachable host)."""
SQLITE_CACHE_KIB: Final = 65536
"""Page cache per SQLite connection, at most (KiB; SQLite's default is 2 MiB). The telemetry index
(mission, UAV, time) takes every UAV's newest rows at a different leaf page: with thousands of
UAVs the pages a batch touches outgrow a small cache, and inserts slow down as the table grows."""
WRITE_OPTION: Final = "skyring_write"
"""Execution option marking write transactions (see :func:`writes`)."""
_PG_UNAVAILABLE_STATES: Final = frozenset({"57P01", "57P02", "57P03", "53300"})
"""SQLSTATEs meaning the server cannot serve now: admin shutdown, crash shutdown, cannot connect
now (starting up, in recovery, shutting down), too many connections (besides class 08,
connection exceptions)."""
_SQLITE_UNAVAILABLE_ERRORS: Final = ("SQLITE_CANTOPEN", "SQLITE_IOERR", "SQLITE_FULL")
"""SQLite error names (prefixes) meaning the file cannot be used now; ``SQLITE_BUSY`` (a lock)
is deliberately not one of them."""

_json_dumps = functools.partial(json.dumps, allow_nan=False, separators=(",", ":"))


def normalize_url(url: str | URL) -> URL:
    """Parse and check a database URL; ``postgresql://`` becomes ``postgresql+psycopg://``.

    Raises ValueError for an unparsable URL, an unsupported scheme or an SQLite URL that is
    not a file."""
    try:
        parsed = make_url(url)
    except Exception as e:  # sqlalchemy raises ArgumentError; normalise to ValueError
        raise ValueError(f"not a database URL: {url!r} ({e})") from None
    scheme = parsed.drivername
    if scheme not in SUPPORTED_SCHEMES:
        raise ValueError(
            f"unsupported database URL scheme {scheme!r}: use sqlite:///PATH (a file) or "
            "postgresql+psycopg://USER@HOST:PORT/DB"
        )
    if scheme == "postgresql":
        parsed = parsed.set(drivername="postgresql+psycopg")
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database or ""
        if database in ("", ":memory:") or database.startswith("file:") or parsed.query.get("mode") == "memory":
            raise ValueError(
                f"unsupported SQLite URL {parsed.render_as_string(hide_password=True)!r}: the store needs a "
                "database file shared by several connections (sqlite:///PATH)"
            )
    return parsed


def make_engine(url: str | URL, *, lock_timeout_s: float | None = None, echo: bool = False) -> Engine:
    """An engine for ``url`` (see the module docstring for what is accepted).

    ``lock_timeout_s``: how long a statement waits for a lock held by another connection
    before failing: SQLite's busy timeout (default :data:`DEFAULT_SQLITE_BUSY_TIMEOUT_S`),
    PostgreSQL's ``lock_timeout`` (default: wait indefinitely). ``echo`` logs SQL.
    """
    parsed = normalize_url(url)
    if lock_timeout_s is not None and not lock_timeout_s > 0:
        raise ValueError(f"lock_timeout_s must be > 0, got {lock_timeout_s}")
    if parsed.get_backend_name() == "sqlite":
        return _sqlite_engine(parsed, lock_timeout_s=lock_timeout_s, echo=echo)
    return _postgresql_engine(parsed, lock_timeout_s=lock_timeout_s, echo=echo)


def writes(engine: Engine) -> Engine:
    """``engine`` for transactions that write (``with writes(engine).begin() as conn: ...``).

    On SQLite such a transaction starts with ``BEGIN IMMEDIATE``: it takes the write lock at
    once, waiting for other writers up to the busy timeout. A plain (deferred) ``BEGIN`` that
    reads first and writes later fails at its first write with "database is locked", without
    waiting, whenever another connection committed in between (WAL snapshot), e.g. a token
    lookup followed by its ``last_used_at`` update while telemetry is being written. Read-only
    work keeps using ``engine.connect()`` (deferred: readers never block writers).
    PostgreSQL ignores the option.
    """
    return engine.execution_options(**{WRITE_OPTION: True})


def is_unavailable(exc: BaseException) -> bool:
    """Whether ``exc`` says the database cannot be reached right now rather than that one
    statement failed (module docstring).

    True for: an error SQLAlchemy recognised as a disconnect (``connection_invalidated``); a
    psycopg ``OperationalError`` or ``InterfaceError`` without SQLSTATE (connection refused,
    server closed the connection, connection closed), SQLSTATE class 08 or one of
    :data:`_PG_UNAVAILABLE_STATES`; an SQLite error named ``SQLITE_CANTOPEN*``, ``SQLITE_IOERR*``
    or ``SQLITE_FULL``. Works on SQLAlchemy's wrapped errors and on the drivers' own (the
    telemetry fast path talks to psycopg directly). False for everything else: lock timeouts
    (SQLSTATE 55P03, ``SQLITE_BUSY``), constraint and data errors, errors not from a database.
    """
    orig: BaseException | None = exc
    if isinstance(exc, DBAPIError):
        if exc.connection_invalidated:
            return True
        orig = exc.orig
    if isinstance(orig, sqlite3.Error):
        return str(getattr(orig, "sqlite_errorname", "")).startswith(_SQLITE_UNAVAILABLE_ERRORS)
    try:
        import psycopg
    except ImportError:  # pragma: no cover - psycopg is a dependency of the store
        return False
    if isinstance(orig, psycopg.Error):
        state = orig.sqlstate
        if state is None:
            return isinstance(orig, (psycopg.OperationalError, psycopg.InterfaceError))
        return state.startswith("08") or state in _PG_UNAVAILABLE_STATES
    return False


def session_factory(engine: Engine) -> sessionmaker[Session]:
    """Sessions bound to ``engine``; objects stay readable after commit (``expire_on_commit=False``)."""
    return sessionmaker(engine, expire_on_commit=False)


def _sqlite_engine(url: URL, *, lock_timeout_s: float | None, echo: bool) -> Engine:
    path = Path(url.database or "").expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    busy_ms = round(1000 * (DEFAULT_SQLITE_BUSY_TIMEOUT_S if lock_timeout_s is None else lock_timeout_s))
    engine = create_engine(url, echo=echo, json_serializer=_json_dumps)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Take transaction control away from pysqlite (its implicit BEGIN comes only before
        # DML); the "begin" listener below emits BEGIN when SQLAlchemy starts a transaction.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            # busy_timeout first: switching to WAL itself may have to wait for a lock.
            cursor.execute(f"PRAGMA busy_timeout = {busy_ms}")
            cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute("PRAGMA synchronous = NORMAL")
            # checkpoint the WAL every ~40 MB instead of ~4 MB: fewer, larger checkpoints roughly
            # doubled the telemetry writer's rows/s at fleet rates (bench/pipeline.py)
            cursor.execute("PRAGMA wal_autocheckpoint = 10000")
            cursor.execute(f"PRAGMA cache_size = -{SQLITE_CACHE_KIB}")
            cursor.execute("PRAGMA foreign_keys = ON")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Any) -> None:
        immediate = connection.get_execution_options().get(WRITE_OPTION, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    return engine


def _postgresql_engine(url: URL, *, lock_timeout_s: float | None, echo: bool) -> Engine:
    connect_args: dict[str, Any] = {}
    if "connect_timeout" not in url.query:
        connect_args["connect_timeout"] = DEFAULT_PG_CONNECT_TIMEOUT_S
    engine = create_engine(url, echo=echo, json_serializer=_json_dumps, pool_pre_ping=True, connect_args=connect_args)
    if lock_timeout_s is not None:
        lock_ms = max(1, round(1000 * lock_timeout_s))

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_connection: Any, _record: Any) -> None:
            with dbapi_connection.cursor() as cursor:
                cursor.execute(f"SET lock_timeout = {lock_ms}")
            dbapi_connection.commit()  # a SET inside a rolled-back transaction would not stick

    return engine
