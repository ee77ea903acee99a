"""The whole system as real processes on loopback: ``skyring serve`` (embedded Zenoh router,
SQLite file), ``skyring target`` and ``skyring agent`` hosts; tests drive it over HTTP and
WebSocket like a client would, and kill processes with SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from protocol.presets import load_preset
from protocol.zenoh_config import free_loopback_port

ADMIN_TOKEN = "skyring-system-admin-0123456789abcdef"


def wait_until(cond: Callable[[], bool], timeout_s: float, every_s: float = 0.1) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if cond():
                return True
        except (httpx.HTTPError, KeyError, ValueError):
            pass
        time.sleep(every_s)
    return False


@dataclass(frozen=True)
class Placement:
    """Where and how an agent host runs: the router endpoint it connects to (None: the system's),
    a command prefix that starts it there (``ip netns exec NAME``) and extra ``skyring agent``
    arguments (``--mode client``)."""

    connect: str | None = None
    wrap: tuple[str, ...] = ()
    args: tuple[str, ...] = ()


@dataclass
class System:
    """Processes of one test, their logs, and an API client."""

    workdir: Path
    http_port: int = field(default_factory=free_loopback_port)
    zenoh_port: int = field(default_factory=free_loopback_port)
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    logs: dict[str, Path] = field(default_factory=dict)

    @property
    def router(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def database_url(self) -> str:
        return f"sqlite:///{self.workdir / 'skyring.db'}"

    def spawn(
        self, name: str, argv: list[str], env: dict[str, str] | None = None, *, wrap: Sequence[str] = ()
    ) -> subprocess.Popen[bytes]:
        """Start ``skyring ARGV`` as ``name``, logging to ``name.log``; ``wrap`` prefixes the command
        (``ip netns exec NS``: it execs the program, so the process is still the one signalled)."""
        log = self.workdir / f"{name}.log"
        self.logs[name] = log
        with log.open("ab") as out:
            proc = subprocess.Popen(
                [*wrap, sys.executable, "-m", "skyring.cli", *argv],
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            )
        self.procs[name] = proc
        return proc

    def serve(self, extra_env: dict[str, str] | None = None, *, wait_for: str = "/readyz") -> subprocess.Popen[bytes]:
        """Start ``skyring serve`` and wait until ``wait_for`` answers 200 (``/healthz``: HTTP is up)."""
        proc = self.spawn(
            "server",
            ["serve", "--port", str(self.http_port), "--log-level", "warning"],
            env={
                "SKYRING_DATABASE_URL": self.database_url,
                "SKYRING_ZENOH_LISTEN": json.dumps([self.router]),
                "SKYRING_ADMIN_TOKEN": ADMIN_TOKEN,
                **(extra_env or {}),
            },
        )
        assert wait_until(lambda: httpx.get(self.base + "/readyz", timeout=2).status_code == 200, 60), self.log(
            "server"
        )
        return proc

    def agents(
        self, spec_path: Path, hosts: dict[str, list[str]], placements: Mapping[str, Placement] | None = None
    ) -> None:
        """One ``skyring agent`` per host with its UAVs, each where its :class:`Placement` says
        (default: a peer of :attr:`router` on loopback)."""
        for host, ids in hosts.items():
            where = (placements or {}).get(host, Placement())
            endpoint = where.connect or self.router
            argv = ["agent", "--from-spec", str(spec_path), "--host-id", host, "--connect", endpoint, *where.args]
            for u in ids:
                argv += ["--id", u]
            self.spawn(host, argv, wrap=where.wrap)

    def target(self) -> None:
        self.spawn("target", ["target", "--id", "target-1", "--connect", self.router])

    def kill(self, name: str) -> None:
        proc = self.procs[name]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)

    def stop(self, name: str) -> int:
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode

    def log(self, name: str) -> str:
        path = self.logs.get(name)
        return path.read_text(errors="replace")[-4000:] if path and path.exists() else ""

    def all_logs(self) -> str:
        return "\n".join(f"--- {n} ---\n{self.log(n)}" for n in self.logs)

    def api(self, method: str, path: str, body: Any = None, timeout_s: float = 30.0) -> Any:
        r = httpx.request(
            method, self.base + path, json=body, timeout=timeout_s, headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}
        )
        assert r.status_code < 400, f"{method} {path}: {r.status_code} {r.text}"
        return r.json() if r.content else None

    def events(self, mission_id: str) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = self.api("GET", f"/api/v1/missions/{mission_id}/events?limit=10000")["events"]
        return out


def storage_worker_pid(server_pid: int) -> int | None:
    """The server's storage worker process (python -m server.ingest.worker), from /proc."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if ppid == server_pid and b"server.ingest.worker" in cmdline:
            return int(entry.name)
    return None


@pytest.fixture
def system(tmp_path: Path) -> Iterator[System]:
    s = System(tmp_path)
    try:
        yield s
    finally:
        for name in reversed(list(s.procs)):
            s.stop(name)


@pytest.fixture
def ring_spec(tmp_path: Path) -> Path:
    path = tmp_path / "paper-4uav-ring.json"
    path.write_text(load_preset("paper-4uav-ring").model_dump_json())
    return path
