"""Write transactions on SQLite take the write lock at BEGIN (server.store.db.writes).

A deferred transaction that reads, then writes after another connection committed, fails at
once with "database is locked" (WAL snapshot; the busy timeout does not apply). That is what a
token lookup followed by its ``last_used_at`` update hit while the API was being fuzzed.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.exc import OperationalError

from server.store import make_engine, repo, upgrade, writes


@pytest.fixture
def sqlite_engine(tmp_path: Path) -> Engine:
    url = f"sqlite:///{tmp_path / 'w.db'}"
    upgrade(url)
    return make_engine(url, lock_timeout_s=5.0)


def _read_then_write(engine: Engine, other_commits: threading.Event, wrote: threading.Event) -> None:
    with engine.begin() as conn:
        conn.execute(text("SELECT COUNT(*) FROM events")).scalar_one()  # read: snapshot taken
        other_commits.set()
        wrote.wait(2.0)  # another connection commits meanwhile (or waits for us)
        repo.append_event(conn, "test.mine")


def _other(engine: Engine, go: threading.Event, wrote: threading.Event, errors: list[Exception]) -> None:
    go.wait(5.0)
    try:
        with writes(engine).begin() as conn:
            repo.append_event(conn, "test.other")
    except Exception as e:
        errors.append(e)
    finally:
        wrote.set()


def test_a_deferred_read_then_write_fails_when_another_writer_committed(sqlite_engine: Engine) -> None:
    go, wrote, errors = threading.Event(), threading.Event(), []
    t = threading.Thread(target=_other, args=(sqlite_engine, go, wrote, errors))
    t.start()
    with pytest.raises(OperationalError, match="database is locked"):
        _read_then_write(sqlite_engine, go, wrote)
    t.join(10)
    assert errors == []


def test_a_write_transaction_waits_instead_and_both_commit(sqlite_engine: Engine) -> None:
    go, wrote, errors = threading.Event(), threading.Event(), []
    t = threading.Thread(target=_other, args=(sqlite_engine, go, wrote, errors))
    t.start()
    # the other writer blocks on our lock (busy timeout) until we commit: wrote is never set meanwhile
    _read_then_write(writes(sqlite_engine), go, threading.Event())
    t.join(10)
    assert errors == []
    with sqlite_engine.connect() as conn:
        types = [e.type for e in repo.list_events(conn, None)]
    assert sorted(types) == ["test.mine", "test.other"]
