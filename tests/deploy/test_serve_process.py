"""``skyring serve`` as a deployment runs it: a malformed setting of any type ends it with one line
naming the variable (exit 2, no traceback), and a normal stop logs no ERROR (docs/operations.md)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml

from protocol.zenoh_config import free_loopback_port
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[2]
TOKEN = "deploy-test-admin-token-0123456789"


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SKYRING_")}
    return {**env, "SKYRING_DATABASE_URL": f"sqlite:///{tmp_path / 's.db'}", "SKYRING_ADMIN_TOKEN": TOKEN, **extra}


@pytest.mark.parametrize(
    ("command", "env", "needle"),
    [
        ("serve", {"SKYRING_ZENOH_LISTEN": "tcp/127.0.0.1:7447"}, "SKYRING_ZENOH_LISTEN: expected a JSON list"),
        ("serve", {"SKYRING_ZENOH_CONNECT": '"tcp/zenoh:7447"'}, "SKYRING_ZENOH_CONNECT: Input should be a valid list"),
        ("serve", {"SKYRING_STALE_AFTER_S": "soon"}, "SKYRING_STALE_AFTER_S: Input should be a valid number"),
        ("serve", {"SKYRING_AUTH_ENABLED": "maybe"}, "SKYRING_AUTH_ENABLED: Input should be a valid boolean"),
        ("serve", {"SKYRING_DATABASE_URL": "not-a-url"}, "SKYRING_DATABASE_URL: not a database URL"),
        ("serve", {"SKYRING_ZENOH_CONFIG_FILE": "/nonexistent/zenoh.json5"}, "SKYRING_ZENOH_CONFIG_FILE: Zenoh config"),
        ("serve", {"SKYRING_ADMIN_TOKEN": "short"}, "SKYRING_ADMIN_TOKEN: admin_token must be at least 16"),
        ("db", {"SKYRING_ZENOH_LISTEN": "[tcp/127.0.0.1:7447]"}, "SKYRING_ZENOH_LISTEN: expected a JSON list"),
    ],
)
def test_a_malformed_setting_exits_2_with_one_line(
    tmp_path: Path, command: str, env: dict[str, str], needle: str
) -> None:
    argv = [command] if command == "serve" else [command, "current"]
    r = subprocess.run(
        [sys.executable, "-m", "skyring.cli", *argv],
        env=_env(tmp_path, **env), capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )  # fmt: skip
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"skyring {command}: error: ") and needle in lines[0], lines[0]
    if "SKYRING_ADMIN_TOKEN" in env:
        assert f"'{env['SKYRING_ADMIN_TOKEN']}'" not in lines[0]  # a secret is never echoed
    assert not (tmp_path / "s.db").exists()  # nothing was started


def _healthcheck(port: int) -> list[str]:
    """The server service's compose healthcheck command, aimed at ``port``."""
    service = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]["server"]
    cmd = list(service["healthcheck"]["test"])
    assert cmd[:2] == ["CMD", "python"]
    return [sys.executable, *(a.replace(":8000/", f":{port}/") for a in cmd[2:])]


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT])
def test_a_normal_stop_logs_no_error(tmp_path: Path, stop: signal.Signals) -> None:
    http, bus = free_loopback_port(), free_loopback_port()
    log = tmp_path / "serve.log"
    argv = ["serve", "--port", str(http), "--zenoh-listen", f"tcp/127.0.0.1:{bus}"]
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "skyring.cli", *argv],
            env=_env(tmp_path), stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path, start_new_session=True,
        )  # fmt: skip

        def ready() -> bool:
            try:
                return httpx.get(f"http://127.0.0.1:{http}/readyz", timeout=2).status_code == 200
            except httpx.HTTPError:
                return proc.poll() is not None

        try:
            assert wait_until(ready, 90, 0.2) and proc.poll() is None, log.read_text()
            assert subprocess.run(_healthcheck(http), capture_output=True, timeout=30).returncode == 0
        finally:
            os.killpg(proc.pid, stop)  # the whole group, as a terminal's Ctrl-C or an init does
            rc = proc.wait(timeout=60)
    text = log.read_text()
    assert rc in (0, -stop, 128 + stop), (rc, text)
    errors = [line for line in text.splitlines() if " ERROR " in line or line.startswith("ERROR")]
    assert errors == [] and "Traceback" not in text, text
    assert "Application shutdown complete" in text, text
    assert subprocess.run(_healthcheck(http), capture_output=True, timeout=30).returncode != 0  # down: unhealthy


def _processes_with(needle: str) -> list[str]:
    """Command lines of running processes that contain ``needle``."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if needle in cmdline:
            found.append(f"{proc.name}: {cmdline}")
    return found


def test_a_start_that_fails_after_the_early_worker_leaves_no_worker_behind(tmp_path: Path) -> None:
    """issue 16 target 6: ``skyring serve`` spawns its storage worker (held) before the station starts;
    when the station then cannot start (its store unreachable), serve exits with an error and the
    worker is gone with it, having opened nothing."""
    http, bus, pg = free_loopback_port(), free_loopback_port(), free_loopback_port()
    url = f"postgresql+psycopg://postgres@127.0.0.1:{pg}/skyring_nowhere_{pg}"  # nothing listens there
    argv = ["serve", "--port", str(http), "--zenoh-listen", f"tcp/127.0.0.1:{bus}"]
    r = subprocess.run(
        [sys.executable, "-m", "skyring.cli", *argv],
        env=_env(tmp_path, SKYRING_DATABASE_URL=url), capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode != 0, r.stderr
    assert "127.0.0.1" in r.stderr and str(pg) in r.stderr, r.stderr  # the store it could not reach is named
    assert wait_until(lambda: not _processes_with(f"skyring_nowhere_{pg}"), 30, 0.2), _processes_with(
        f"skyring_nowhere_{pg}"
    )
