"""`skyring db upgrade|current` on a real SQLite file."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path


def _db(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skyring.cli", "db", *args], capture_output=True, text=True, timeout=120, env=env
    )


def test_upgrade_creates_the_schema_and_is_idempotent(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'sub' / 'store.db'}"
    before = _db("current", "--url", url)
    assert before.returncode == 0, before.stderr
    assert json.loads(before.stdout)["up_to_date"] is False
    for _ in range(2):
        up = _db("upgrade", "--url", url)
        assert up.returncode == 0, up.stderr
        out = json.loads(up.stdout)
        assert out["up_to_date"] is True and out["revision"] == out["head"]
    tables = {
        r[0]
        for r in sqlite3.connect(tmp_path / "sub" / "store.db").execute(
            "select name from sqlite_master where type='table'"
        )
    }
    assert {"missions", "mission_uavs", "uavs", "telemetry", "events", "api_tokens", "alembic_version"} <= tables


def test_bad_url_exits_2_with_one_line() -> None:
    proc = _db("upgrade", "--url", "mysql://nowhere/x")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("skyring db: error: unsupported database URL scheme 'mysql'")
    assert len(proc.stderr.strip().splitlines()) == 1


def test_unreachable_postgres_exits_2(tmp_path: Path) -> None:
    proc = _db("current", "--url", "postgresql+psycopg://postgres@127.0.0.1:1/none")
    assert proc.returncode == 2, proc.stdout
    assert "skyring db: error: database error:" in proc.stderr
    assert "Traceback" not in proc.stderr
