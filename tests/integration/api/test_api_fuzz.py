"""Property-based fuzzing of every route from the OpenAPI document (schemathesis): no input,
however malformed, gets a 5xx (issue "Ground station": never a 500 for bad input).

Runs the ``schemathesis`` CLI with a fixed seed against a real ``skyring serve`` process (an
admin token, so every route is reachable), in its examples, coverage, fuzzing and stateful
phases (the stateful phase creates missions and drives them through their transitions).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.system.conftest import ADMIN_TOKEN, System

pytestmark = pytest.mark.timeout(600)


def test_no_generated_request_gets_a_server_error(tmp_path: Path) -> None:
    cli = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    assert cli is not None, "schemathesis is a dev dependency (pyproject)"
    system = System(tmp_path)
    system.serve(extra_env={"SKYRING_COMMAND_TIMEOUT_S": "0.3", "SKYRING_COMMAND_ATTEMPTS": "1"})
    try:
        run = subprocess.run(
            [cli, "run", f"{system.base}/openapi.json", "-H", f"Authorization: Bearer {ADMIN_TOKEN}",
             "--checks", "not_a_server_error", "--max-examples", "25", "--seed", "20261213", "--no-color"],
            capture_output=True, text=True, timeout=500,
        )  # fmt: skip
        report = run.stdout[-6000:] + run.stderr[-2000:]
        assert run.returncode == 0, report + "\n" + system.log("server")
        assert "Server error" not in run.stdout, report
    finally:
        system.stop("server")
    assert "unhandled error" not in system.log("server"), system.log("server")
