"""Fixtures of the resilience suite: faults made on purpose, each test bounded in time and using
only loopback addresses and directories it creates itself.

``pg_cluster``: a private PostgreSQL cluster for one test (:class:`PgCluster`), so a test can stop
and start the server (``pg_ctl -m immediate``) without touching the machine's own PostgreSQL at
127.0.0.1:5432 or any other test's database. It is made with ``initdb`` (trust authentication,
superuser ``postgres``) in a fresh temporary directory, listens on a free loopback port and
keeps its Unix socket in that directory; ``fsync`` is off (the fault here is a killed server,
not a lost operating system, so what was written survives in the page cache either way). As
root, every PostgreSQL binary runs as the ``postgres`` user (``runuser -u postgres --``), which
then owns the directory. The binaries come from ``SKYRING_PG_BINDIR``, else the newest
``/usr/lib/postgresql/*/bin``, else ``pg_ctl`` on PATH; without them the test is skipped, or
fails when ``SKYRING_REQUIRE_POSTGRES=1`` (CI).

``resilience_report``: ``resilience_report(figures)`` prints the one ``RESILIENCE {json}`` line
each test ends with (and returns it).
"""

from __future__ import annotations

import json
import os
import pwd
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn

import pytest

from protocol.zenoh_config import free_loopback_port

_PG_USER = "postgres"


@pytest.fixture
def resilience_report() -> Callable[[dict[str, Any]], str]:
    """``resilience_report(figures)``: print (and return) the test's ``RESILIENCE {json}`` line."""

    def report(figures: dict[str, Any]) -> str:
        line = "RESILIENCE " + json.dumps(figures)
        print(line, flush=True)
        return line

    return report


def pg_bindir() -> Path | None:
    """Where ``initdb`` and ``pg_ctl`` are (module docstring), or None."""
    candidates: list[Path] = []
    if env := os.environ.get("SKYRING_PG_BINDIR"):
        candidates.append(Path(env))
    versions = [p for p in Path("/usr/lib/postgresql").glob("*/bin") if p.parent.name.isdigit()]
    candidates += sorted(versions, key=lambda p: int(p.parent.name), reverse=True)
    if on_path := shutil.which("pg_ctl"):
        candidates.append(Path(on_path).resolve().parent)
    return next((c for c in candidates if (c / "initdb").is_file() and (c / "pg_ctl").is_file()), None)


class PgCluster:
    """One private PostgreSQL cluster: ``root`` (its directory), ``port`` (on 127.0.0.1),
    :attr:`url` (the ``postgres`` database as superuser ``postgres``, no password).

    :meth:`init` once, then :meth:`start` and :meth:`stop` as often as a test needs; each
    returns how long the command took (s). Commands that fail raise ``RuntimeError`` with
    their output and the end of the server log."""

    def __init__(self, bindir: Path, root: Path, port: int, *, run_as: str | None) -> None:
        self.bindir = bindir
        self.root = root
        self.port = port
        self.run_as = run_as
        self.data = root / "data"
        self.log = root / "server.log"

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, tool: str, *args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
        cmd = [str(self.bindir / tool), *args]
        if self.run_as is not None:
            cmd = ["runuser", "-u", self.run_as, "--", *cmd]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False, cwd=self.root)

    def _check(self, done: subprocess.CompletedProcess[str], what: str) -> None:
        if done.returncode != 0:
            raise RuntimeError(f"{what} failed ({done.returncode}): {done.stdout}{done.stderr}\n{self.log_tail()}")

    def init(self) -> None:
        """``initdb`` and the settings of the module docstring."""
        done = self._run("initdb", "-D", str(self.data), "-U", _PG_USER, "-A", "trust", "-E", "UTF8",
                         "--no-sync", "--no-instructions", timeout_s=120.0)  # fmt: skip
        self._check(done, "initdb")
        with (self.data / "postgresql.conf").open("a") as conf:
            conf.write(
                f"\nport = {self.port}\nlisten_addresses = '127.0.0.1'\n"
                f"unix_socket_directories = '{self.root}'\nfsync = off\n"
            )

    def start(self, timeout_s: float = 30.0) -> float:
        """Start the server and wait until it accepts connections (s taken)."""
        t0 = time.monotonic()
        done = self._run("pg_ctl", "-D", str(self.data), "-l", str(self.log), "-w", "-t", str(round(timeout_s)),
                         "start", timeout_s=timeout_s + 10)  # fmt: skip
        self._check(done, "pg_ctl start")
        return time.monotonic() - t0

    def stop(self, mode: str = "fast", timeout_s: float = 30.0) -> float:
        """``pg_ctl -m MODE stop`` ("smart", "fast" or "immediate": every server process is
        killed at once, no checkpoint, crash recovery at the next start); s taken."""
        t0 = time.monotonic()
        done = self._run("pg_ctl", "-D", str(self.data), "-m", mode, "-w", "-t", str(round(timeout_s)), "stop",
                         timeout_s=timeout_s + 10)  # fmt: skip
        self._check(done, f"pg_ctl -m {mode} stop")
        return time.monotonic() - t0

    def running(self) -> bool:
        return self._run("pg_ctl", "-D", str(self.data), "status").returncode == 0

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def _unavailable(reason: str) -> NoReturn:
    if os.environ.get("SKYRING_REQUIRE_POSTGRES") == "1":
        pytest.fail(f"SKYRING_REQUIRE_POSTGRES=1 but a private PostgreSQL cluster cannot be made: {reason}")
    pytest.skip(f"no private PostgreSQL cluster ({reason}); set SKYRING_REQUIRE_POSTGRES=1 to fail instead")


@pytest.fixture
def pg_cluster() -> Iterator[PgCluster]:
    """A started private cluster (module docstring), stopped and deleted after the test."""
    bindir = pg_bindir()
    if bindir is None:
        _unavailable("initdb/pg_ctl not found (SKYRING_PG_BINDIR, /usr/lib/postgresql/*/bin, PATH)")
    run_as: str | None = None
    if os.geteuid() == 0:  # initdb refuses to run as root
        try:
            pwd.getpwnam(_PG_USER)
        except KeyError:
            _unavailable(f"running as root and there is no {_PG_USER!r} user to run PostgreSQL as")
        run_as = _PG_USER
    root = Path(tempfile.mkdtemp(prefix="skyring-pg-"))  # not under pytest's tmp_path: mode 0700 of root's
    cluster = PgCluster(bindir, root, free_loopback_port(), run_as=run_as)
    try:
        if run_as is not None:
            shutil.chown(root, run_as)
        cluster.init()
        cluster.start()
        yield cluster
    finally:
        if cluster.data.is_dir() and cluster.running():
            cluster.stop("immediate")
        shutil.rmtree(root, ignore_errors=True)
