"""The PostgreSQL parameter is skipped when PostgreSQL is unreachable, and fails instead when
SKYRING_REQUIRE_POSTGRES=1 (what CI sets), so CI can never pass on SQLite alone."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent
ONE_TEST = f"{HERE / 'test_store_migrations.py'}::test_second_upgrade_is_a_no_op"


def _run(require: bool) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in {"SKYRING_REQUIRE_POSTGRES", "PYTEST_ADDOPTS"}}
    env["SKYRING_TEST_POSTGRES_URL"] = "postgresql+psycopg://postgres@127.0.0.1:1/test"  # nothing listens there
    if require:
        env["SKYRING_REQUIRE_POSTGRES"] = "1"
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rfEs", "-p", "no:cacheprovider", ONE_TEST],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=HERE.parents[3],
    )


@pytest.mark.parametrize("require", [False, True], ids=["optional", "required"])
def test_unreachable_postgres_skips_or_fails(require: bool) -> None:
    proc = _run(require)
    out = proc.stdout + proc.stderr
    if require:
        assert proc.returncode != 0, out
        assert "SKYRING_REQUIRE_POSTGRES=1 but PostgreSQL at postgresql+psycopg://postgres@127.0.0.1:1/test" in out
        assert "1 passed" in out  # the SQLite parameter still ran
    else:
        assert proc.returncode == 0, out
        assert "1 passed, 1 skipped" in out, out
        assert "unreachable" in out and "SKYRING_REQUIRE_POSTGRES=1" in out
