"""``skyring demo`` whose mission is deleted through the API (issue 15): it says so once, keeps
tailing the fleet, and stops cleanly without trying to complete a mission that is gone."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from protocol.zenoh_config import free_loopback_port

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]


def _wait_for(log: Path, pattern: str, timeout_s: float, proc: subprocess.Popen[bytes]) -> re.Match[str]:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        found = re.search(pattern, log.read_text(errors="replace"))
        if found:
            return found
        time.sleep(0.2)
    raise AssertionError(f"no {pattern!r} in:\n{log.read_text(errors='replace')}")


def test_a_demo_whose_mission_is_deleted_says_so_once_and_keeps_tailing_the_fleet(tmp_path: Path) -> None:
    http_port, zenoh_port = free_loopback_port(), free_loopback_port()
    log = tmp_path / "demo.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "skyring.cli", "demo", f"--port={http_port}", f"--zenoh-port={zenoh_port}",
             f"--database-url=sqlite:///{tmp_path / 'demo.db'}", "--time-scale=10"],
            stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
    try:
        token = _wait_for(log, r"operator token: (\S+)", 120, proc).group(1)
        mission = _wait_for(log, r"mission:\s+(m-[0-9a-f]+) \(running\)", 30, proc).group(1)
        base, headers = f"http://127.0.0.1:{http_port}", {"Authorization": f"Bearer {token}"}
        r = httpx.post(f"{base}/api/v1/missions/{mission}/abort", headers=headers, timeout=30)
        assert r.status_code == 200, r.text
        r = httpx.delete(f"{base}/api/v1/missions/{mission}", headers=headers, timeout=30)
        assert r.status_code == 204, r.text
        _wait_for(log, rf"mission {mission} is gone \(deleted\); tailing the fleet", 30, proc)
        _wait_for(log, r"fleet: uav-\d \w+", 30, proc)  # it tails the fleet's links now
        time.sleep(5.0)  # five more polls: still running, and the deletion is not said again
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0, log.read_text()
        text = log.read_text(errors="replace")
        assert text.count("is gone") == 1, text
        assert "events not readable" not in text and "could not complete" not in text, text
        assert "404" not in text, text
        assert "skyring demo: stopped" in text and "Traceback" not in text, text
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
