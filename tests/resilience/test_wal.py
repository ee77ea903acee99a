"""The WAL reader of the server-kill test (tests/resilience/wal.py) on a real SQLite database: a
transaction whose pages spilled into the WAL is uncommitted until its COMMIT frame is written."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from tests.resilience.wal import WalTail


def test_frames_of_an_open_transaction_are_uncommitted_until_it_commits(tmp_path: Path) -> None:
    db_path = tmp_path / "w.db"
    tail = WalTail(db_path.with_name("w.db-wal"))
    assert tail.uncommitted() == 0  # no WAL yet
    db = sqlite3.connect(db_path, isolation_level=None)
    try:
        db.execute("PRAGMA journal_mode = WAL")
        db.execute("PRAGMA cache_size = 5")  # pages: a large transaction spills into the WAL before COMMIT
        db.execute("CREATE TABLE t (x BLOB)")
        assert tail.uncommitted() == 0  # the CREATE committed
        db.execute("BEGIN")
        for _ in range(200):
            db.execute("INSERT INTO t VALUES (randomblob(4000))")
        open_frames = tail.uncommitted()
        db.execute("COMMIT")
        assert open_frames >= 50, open_frames  # ~200 pages written, most spilled before the COMMIT
        assert tail.uncommitted() == 0
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # the WAL starts again (new salts)
        db.execute("BEGIN")
        for _ in range(200):
            db.execute("INSERT INTO t VALUES (randomblob(4000))")
        assert tail.uncommitted() >= 50
        db.execute("ROLLBACK")
    finally:
        db.close()
