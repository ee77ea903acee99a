"""TelemetryWriter against real SQLite and PostgreSQL when a COMMIT is cut off by a lost
connection: whether or not the database had committed, the batch ends up stored exactly once
(the idempotency probe of server.store.outage, run by each attempt in its own transaction)."""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from typing import Any

import psycopg
import pytest
from sqlalchemy import Engine

from protocol.messages import UavState
from server.store import repo
from server.store.writer import TelemetryWriter

StateFactory = Callable[..., UavState]


def _lost_connection(engine: Engine) -> Exception:
    if engine.dialect.name == "sqlite":
        e = sqlite3.OperationalError("disk I/O error")
        e.sqlite_errorname = "SQLITE_IOERR"
        return e
    return psycopg.OperationalError("consuming input failed: server closed the connection unexpectedly")


@pytest.mark.parametrize("committed", [True, False], ids=["committed", "not-committed"])
def test_a_cut_off_commit_stores_the_batch_exactly_once(
    engine: Engine, make_state: StateFactory, monkeypatch: pytest.MonkeyPatch, committed: bool
) -> None:
    real_commit = engine.dialect.do_commit
    cuts = [1]

    def cut_commit(dbapi_connection: Any) -> None:
        if cuts[0] > 0:  # the first COMMIT: the driver reports a lost connection
            cuts[0] -= 1
            if committed:  # ... after the server had committed (the client cannot know)
                real_commit(dbapi_connection)
            raise _lost_connection(engine)
        real_commit(dbapi_connection)

    monkeypatch.setattr(engine.dialect, "do_commit", cut_commit)
    with TelemetryWriter(engine, max_delay_s=0.05, retry_backoff_s=0.01) as writer:
        assert writer.offer_many([make_state("uav-1", seq) for seq in range(50)]) == 50
        assert writer.flush(timeout=20)
        for seq in range(50, 60):
            assert writer.offer(make_state("uav-1", seq), mission_id="m-1")
        assert writer.flush(timeout=20)
        stats = writer.stats()
    assert cuts == [0]
    assert stats["written"] == 60 and stats["dropped"] == 0
    assert stats["write_errors"] == 1 and stats["outages"] == 1 and stats["store_unavailable"] == 0
    assert stats["commits_recovered"] == int(committed)
    with engine.connect() as conn:
        coverage = repo.seq_coverage(conn, "m-1", "uav-1")
    assert (coverage.min_seq, coverage.max_seq, coverage.rows, coverage.distinct) == (0, 59, 60, 60)
