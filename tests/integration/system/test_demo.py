"""``skyring demo`` (what ``make run`` runs): the whole system up, driven through the API, stopped by Ctrl-C."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from protocol.zenoh_config import free_loopback_port

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]


def _port_free(port: int) -> bool:
    """Nobody listens on the port (connections of the closed listener may linger in TIME_WAIT)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _processes_with(needle: str) -> list[int]:
    """PIDs of live processes whose command line contains ``needle``."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if needle in cmdline:
            out.append(int(entry.name))
    return out


def test_demo_starts_everything_prints_url_and_token_and_stops_cleanly_on_ctrl_c(tmp_path: Path) -> None:
    http_port, zenoh_port = free_loopback_port(), free_loopback_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "skyring.cli", "demo", "--port", str(http_port), "--zenoh-port", str(zenoh_port),
         "--database-url", f"sqlite:///{tmp_path / 'demo.db'}", "--time-scale", "10"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            lines.append(raw.decode(errors="replace"))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        end = time.monotonic() + 90
        token = mission = None
        while time.monotonic() < end and proc.poll() is None and (token is None or mission is None):
            text = "".join(lines)
            t = re.search(r"operator token: (\S+)", text)
            m = re.search(r"mission:\s+(m-[0-9a-f]+) \(running\)", text)
            token, mission = (t.group(1) if t else None), (m.group(1) if m else None)
            time.sleep(0.2)
        text = "".join(lines)
        assert token and mission, text
        assert f"http://127.0.0.1:{http_port}/" in text
        headers = {"Authorization": f"Bearer {token}"}
        got = httpx.get(f"http://127.0.0.1:{http_port}/api/v1/missions/{mission}", headers=headers, timeout=10).json()
        assert got["state"] == "running" and len(got["uavs"]) == 4
        assert len(_processes_with(f"tcp/127.0.0.1:{zenoh_port}")) == 4  # target, 2 agent hosts, storage worker
        assert len(_processes_with(f"serve --port {http_port}")) == 1
        assert [u["uav_id"] for u in got["uavs"]] == ["uav-1", "uav-3", "uav-2", "uav-4"]  # CCW slots
        fleet = httpx.get(f"http://127.0.0.1:{http_port}/api/v1/uavs", headers=headers, timeout=10).json()
        assert {u["uav_id"] for u in fleet["uavs"] if u["link"] == "active"} == {"uav-1", "uav-2", "uav-3", "uav-4"}

        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0, "".join(lines)
        reader.join(5)
        text = "".join(lines)
        assert f"mission {mission} completed" in text and "skyring demo: stopped" in text
        assert "Traceback" not in text, text
        assert _port_free(http_port) and _port_free(zenoh_port)
        # the target and agents (connected to the router) and the server (on the HTTP port) are gone
        assert _processes_with(f"tcp/127.0.0.1:{zenoh_port}") == []
        assert _processes_with(f"serve --port {http_port}") == []
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_a_killed_demo_leaves_no_process_behind(tmp_path: Path) -> None:
    """SIGKILL of the demo itself: the kernel stops its children (PR_SET_PDEATHSIG)."""
    http_port, zenoh_port = free_loopback_port(), free_loopback_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "skyring.cli", "demo", "--port", str(http_port), "--zenoh-port", str(zenoh_port),
         "--database-url", f"sqlite:///{tmp_path / 'demo.db'}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path,
    )  # fmt: skip
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and len(_processes_with(f"tcp/127.0.0.1:{zenoh_port}")) < 3:
            time.sleep(0.2)
        assert len(_processes_with(f"tcp/127.0.0.1:{zenoh_port}")) >= 3  # agents, target, storage worker
    finally:
        proc.kill()
        proc.wait()
    end = time.monotonic() + 30
    while time.monotonic() < end and (
        _processes_with(f"tcp/127.0.0.1:{zenoh_port}") or _processes_with(f"serve --port {http_port}")
    ):
        time.sleep(0.2)
    assert _processes_with(f"tcp/127.0.0.1:{zenoh_port}") == []
    assert _processes_with(f"serve --port {http_port}") == []
