"""``skyring router`` as a real process: an agent-like peer and a client (the ground station's mode)
exchange a state through it; SIGTERM and SIGINT end it with status 0; bad flags exit 2 with one line."""

from __future__ import annotations

import contextlib
import queue
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from protocol.zenoh_config import build_config, free_loopback_port, has_match
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]


def _start(*args: str) -> tuple[subprocess.Popen[str], str]:
    """The router process and the zid it announces on its first stderr line."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "skyring.cli", "router", *args], stderr=subprocess.PIPE, text=True, cwd=ROOT
    )
    assert proc.stderr is not None
    first = proc.stderr.readline()  # written once the session is open
    assert first.startswith("skyring router: ") and " listening on " in first, first
    return proc, first.split()[2]


@pytest.mark.parametrize(
    ("config", "stop"),
    [(ROOT / "deploy" / "zenoh" / "router.json5", signal.SIGTERM), (None, signal.SIGINT)],
    ids=["compose-config-sigterm", "flags-only-sigint"],
)
def test_a_peer_and_a_client_exchange_a_state_through_it(
    sessions: list[zenoh.Session], config: Path | None, stop: signal.Signals
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    proc, zid = _start("--listen", endpoint, *(["--config", str(config)] if config else []))
    try:
        peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))  # as `skyring agent` opens it
        client = zenoh.open(build_config(mode="client", connect=[endpoint]))  # as the ground station joins
        sessions += [peer, client]
        assert [str(z) for z in client.info.routers_zid()] == [zid]  # this router, no other
        got: queue.Queue[bytes] = queue.Queue()
        client.declare_subscriber("skyring/uav/uav-1/state", lambda s: got.put(s.payload.to_bytes()))
        pub = peer.declare_publisher("skyring/uav/uav-1/state")
        assert wait_until(lambda: has_match(pub), 10), "the client's subscriber never reached the peer"
        pub.put(b'{"v": 1, "uav_id": "uav-1", "seq": 7}')
        assert got.get(timeout=5) == b'{"v": 1, "uav_id": "uav-1", "seq": 7}'
    finally:
        proc.send_signal(stop)
        started = time.monotonic()
        rc = proc.wait(timeout=30)
    assert proc.stderr is not None
    rest = proc.stderr.read()
    assert rc == 0 and "Traceback" not in rest, rest
    print(f"router stopped {time.monotonic() - started:.2f} s after {stop.name}")


def test_without_a_config_file_an_exposed_endpoint_is_warned_about() -> None:
    proc, _ = _start("--listen", "tcp/127.0.0.1:0", "--listen", f"tcp/0.0.0.0:{free_loopback_port()}")
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=60)
    # read through the text wrapper: its readline() in _start may have buffered the warning too
    # (communicate() with a timeout reads the raw pipe and would miss it)
    assert proc.stderr is not None
    err = proc.stderr.read()
    lines = err.strip().splitlines()
    assert rc == 0 and len(lines) == 1, err
    assert "tcp/0.0.0.0:" in lines[0] and "authenticates no one" in lines[0]


@contextlib.contextmanager
def _busy_port() -> Iterator[int]:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        yield taken.getsockname()[1]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--listen", "tcp/nohost"], "must be tcp/host:port"),
        (["--listen", "http/127.0.0.1:80"], "unsupported protocol 'http'"),
        (["--config", "/nonexistent/router.json5"], "does not exist"),
        (["--bogus"], "unrecognized arguments: --bogus"),
        (["--listen", "tcp/127.0.0.1:{busy}"], "Address already in use"),
    ],
)
def test_bad_flags_exit_2_with_one_line(args: list[str], needle: str) -> None:
    with _busy_port() as busy:
        argv = [a.format(busy=busy) for a in args]
        r = subprocess.run(
            [sys.executable, "-m", "skyring.cli", "router", *argv], capture_output=True, text=True, timeout=60
        )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr
    assert lines[0].startswith(("skyring router: error:", "skyring: error:")), lines
