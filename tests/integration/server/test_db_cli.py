"""`skyring db upgrade|current` on a real SQLite file."""

from __future__ import annotations

import json
import os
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


def test_upgrade_takes_the_url_from_the_environment_or_an_env_file(empty_db_url: str, tmp_path: Path) -> None:
    """On SQLite and PostgreSQL (a schema of this run's scratch database): SKYRING_DATABASE_URL in
    the environment, in ``--env-file``, or in ``./.env`` of the working directory."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("SKYRING_")}
    up = _db("upgrade", env={**base, "SKYRING_DATABASE_URL": empty_db_url})
    assert up.returncode == 0, up.stderr
    assert json.loads(up.stdout)["up_to_date"] is True
    env_file = tmp_path / "store.env"
    env_file.write_text(f"SKYRING_DATABASE_URL={empty_db_url}\n")
    cur = _db("current", "--env-file", str(env_file), env=base)
    assert cur.returncode == 0, cur.stderr
    assert json.loads(cur.stdout)["up_to_date"] is True
    workdir = tmp_path / "work"
    workdir.mkdir()
    (workdir / ".env").write_text(f"SKYRING_DATABASE_URL={empty_db_url}\n")
    here = subprocess.run(
        [sys.executable, "-m", "skyring.cli", "db", "current"],
        capture_output=True, text=True, timeout=120, env={**base, "PYTHONPATH": str(Path.cwd())}, cwd=workdir,
    )  # fmt: skip
    assert here.returncode == 0, here.stderr
    assert json.loads(here.stdout)["up_to_date"] is True  # not the default var/skyring.db
    assert not (workdir / "var").exists()
    missing = _db("current", "--env-file", str(tmp_path / "nope.env"), env=base)
    assert (
        missing.returncode == 2
        and missing.stderr.strip() == f"skyring db: error: --env-file {tmp_path / 'nope.env'}: no such file"
    )
