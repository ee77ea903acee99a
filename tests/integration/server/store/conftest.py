"""One store test suite, two databases: the ``db_url``/``engine`` fixtures (a fresh SQLite
file and a fresh PostgreSQL schema per test) live in ``tests/integration/server/conftest.py``;
here are the store-only helpers (state factory, write lock, poller).
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager

import pytest
from sqlalchemy import create_engine
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

from protocol.messages import UavState
from tests.waiting import wait_until as poll

StateFactory = Callable[..., UavState]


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
    return poll(predicate, timeout_s, 0.005)


@pytest.fixture
def wait_for() -> Callable[..., bool]:
    """The :func:`wait_until` poller, as a fixture."""
    return wait_until
