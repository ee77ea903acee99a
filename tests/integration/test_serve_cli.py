"""``skyring serve`` refuses bad settings and busy ports with one line and exit status 2."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from protocol.zenoh_config import free_loopback_port


def _serve(tmp_path: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skyring.cli", "serve", *args],
        env={**os.environ, "SKYRING_DATABASE_URL": f"sqlite:///{tmp_path / 's.db'}", **env},
        capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("env", "needle"),
    [
        ({"SKYRING_PORT": "http"}, "SKYRING_PORT"),
        ({"SKYRING_HOST": "0.0.0.0", "SKYRING_AUTH_ENABLED": "false"}, "auth_enabled=false"),
        ({"SKYRING_STALE_AFTER_S": "nan"}, "SKYRING_STALE_AFTER_S"),
        ({"SKYRING_LOST_AFTER_S": "0.5"}, "lost_after_s"),
        ({"SKYRING_DATABASE_URL": "mysql://x/y"}, "SKYRING_DATABASE_URL"),
        ({"SKYRING_ZENOH_LISTEN": '["udp/nowhere"]'}, "SKYRING_ZENOH_LISTEN"),
        ({"SKYRING_ADMIN_TOKEN": "short"}, "admin_token"),
    ],
)
def test_bad_settings_exit_2_with_one_line(tmp_path: Path, env: dict[str, str], needle: str) -> None:
    r = _serve(tmp_path, **env)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("skyring serve: error:") and needle in lines[0], r.stderr


def test_a_busy_port_is_refused_before_starting(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = _serve(tmp_path, "--port", str(port))
        assert r.returncode == 2 and f"127.0.0.1:{port}" in r.stderr and "HTTP" in r.stderr, r.stderr
        free = free_loopback_port()
        r = _serve(tmp_path, "--port", str(free), SKYRING_ZENOH_LISTEN=f'["tcp/127.0.0.1:{port}"]')
        assert r.returncode == 2 and "Zenoh router" in r.stderr, r.stderr
    assert not (tmp_path / "s.db").exists()  # nothing was started
