"""A consumer that stops reading does not stall the others (docs/wire.md §5; protocol.bus_auth.qos_for).

A real authenticated router from issued credentials, and real processes on it as clients: host-1
publishes BLOCK states of uav-1 (1 kB, up to 10 000/s), the storage identity reads them, and host-2
reads them too and holds uav-2's liveliness token. host-2 is SIGSTOPped until the storage reader has
had ``FILL_BYTES`` more (more than loopback TCP's buffers toward host-2 can hold, so the router's
queue toward host-2 is full whatever the machine's speed), then continued. Every session's lease is
long (``LEASE_MS``), so no link ends by lease while host-2 is stopped.

- With the fleet's QoS (the default of issued credentials): states toward host-2 are sent DROP, so
  the router never waits on its full queue: host-2's link and its token stay (no liveliness DELETE),
  it misses states (fewer received than sent), and the storage reader, still BLOCK, gets every one.
- The control, the same router with the overwrite taken out: the router waits on host-2's queue for
  its ``wait_before_close`` and then closes host-2's link (its token is withdrawn, seen here as host-2
  resumes: what the station would have taken for its UAVs' loss), while the storage reader's states
  stall behind the wait.

- The station's commands to the stopped host (10, through its own command path) go at a priority of
  their own and cost host-2 nothing; a third run with them at the states' priority shows why: they
  wait behind the full state queue, and the router closes host-2's link after all.

Figures (``RESILIENCE {json}``): per arm, sent / received by each reader, the storage reader's
longest gap while host-2 was stopped, and the token's withdrawals. Not asserted on time: the gap is
a figure; the assertions are the token, the counts and what each reader got.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol import Command, Keys, build_config, command_client, free_loopback_port
from protocol.bus_auth import Identity, issue
from protocol.command_client import AttemptFailed, zenoh_attempt
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parents[3]
KEYS = Keys()
PAYLOAD_BYTES = 1000
RATE_PER_S = 10_000
FILL_BYTES = 80_000_000
"""What the storage reader must receive while host-2 is stopped: more than the ~36 MB loopback TCP
can buffer toward host-2 here (tcp_rmem max 32 MiB + tcp_wmem max 4 MiB) and Zenoh's queue."""
FILL_TIMEOUT_S = 45.0
"""At most this long stopped (the bus carries >= 1.8 MB/s even on a slow machine)."""
LEASE_MS = 60_000
"""Every session's Zenoh lease here (Zenoh's default 10 s): a stop as long as FILL_TIMEOUT_S must
never end host-2's link by lease, only by the router's wait, which is what the test tells apart."""


def _lease(config: zenoh.Config) -> zenoh.Config:
    config.insert_json5("transport/link/tx/lease", json.dumps(LEASE_MS))
    return config


def _client(port: int, creds: str) -> zenoh.Session:
    return zenoh.open(_lease(build_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"], credentials=creds)))


def _role_publisher(port: int, creds: str) -> None:
    """Publish uav-1 states until stdin closes; then print how many were sent."""
    session = _client(port, creds)
    pub = session.declare_publisher(KEYS.uav_state("uav-1"), congestion_control=zenoh.CongestionControl.BLOCK)
    done = threading.Event()

    def until_stdin_closes() -> None:
        sys.stdin.read()
        done.set()

    threading.Thread(target=until_stdin_closes, daemon=True).start()
    payload, sent, t0 = b"x" * PAYLOAD_BYTES, 0, time.monotonic()
    while not done.is_set() and sent < 10_000_000:
        ahead = t0 + sent / RATE_PER_S - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
        pub.put(payload)
        sent += 1
    print(json.dumps({"sent": sent}), flush=True)
    session.close()  # type: ignore[no-untyped-call]


def _role_reader(port: int, creds: str) -> None:
    """Read every UAV state and hold uav-2's token until stdin closes; then print the count."""
    session = _client(port, creds)
    count = [0]

    def on_sample(_: zenoh.Sample) -> None:
        count[0] += 1

    session.declare_subscriber(KEYS.all_uav_states, on_sample)
    cmd_q = session.declare_queryable(KEYS.uav_cmd("uav-2"), lambda q: q.reply_err(b"not flying"))
    token = session.liveliness().declare_token(KEYS.alive_uav("uav-2"))
    print("ready", flush=True)
    sys.stdin.read()
    print(json.dumps({"received": count[0]}), flush=True)
    token.undeclare()  # type: ignore[no-untyped-call]
    cmd_q.undeclare()  # type: ignore[no-untyped-call]
    session.close()  # type: ignore[no-untyped-call]


class Reader:
    """The storage reader, in this process: counts and receipt gaps (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.count = 0
        self.last = 0.0
        self.max_gap_s = 0.0
        self.watching = False

    def __call__(self, _: zenoh.Sample) -> None:
        now = time.monotonic()
        with self.lock:
            if self.watching and self.count:
                self.max_gap_s = max(self.max_gap_s, now - self.last)
            self.count += 1
            self.last = now

    def received(self) -> int:
        with self.lock:
            return self.count


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return issue(
        tmp_path_factory.mktemp("bus") / "bus",
        [
            Identity("router", "router"),
            Identity("storage", "storage"),
            Identity("station", "station"),
            Identity("host-1", "agent", uav_ids=("uav-1",), host_id="host-1"),
            Identity("host-2", "agent", uav_ids=("uav-2",), host_id="host-2"),
        ],
    )


def _spawn(role: str, port: int, creds: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, __file__, role, str(port), str(creds)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT,
    )  # fmt: skip


def _finish(proc: subprocess.Popen[str]) -> dict[str, Any]:
    """Close its stdin and read its last line (its figures)."""
    out, _ = proc.communicate(timeout=60)
    return dict(json.loads(out.strip().splitlines()[-1]))


@contextlib.contextmanager
def _stopped(proc: subprocess.Popen[str]) -> Iterator[None]:
    proc.send_signal(signal.SIGSTOP)
    try:
        yield
    finally:
        proc.send_signal(signal.SIGCONT)


def _commands(session: zenoh.Session, n: int) -> int:
    """``n`` station commands to the stopped uav-2 through the station's own command path
    (:func:`protocol.command_client.zenoh_attempt`); how many got any answer (none is expected)."""
    answered = 0
    for k in range(n):
        cmd = Command(op="hold", command_id=f"c-{k}", stamp_ns=time.time_ns(), t_s=0.0)
        answered += not isinstance(zenoh_attempt(session, KEYS, "uav-2", cmd, 0.3), AttemptFailed)
    return answered


def _run(files: dict[str, Path], *, fleet_qos: bool, commands: int = 0) -> dict[str, Any]:
    port = free_loopback_port()
    config = _lease(
        build_config(
            mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False, credentials=files["router"]
        )
    )
    assert len(json.loads(config.get_json("qos/network"))) == 1  # issued credentials carry the overwrite
    if not fleet_qos:
        config.insert_json5("qos/network", "[]")
    withdrawn: list[float] = []
    declared: list[float] = []
    procs: list[subprocess.Popen[str]] = []
    with contextlib.ExitStack() as stack:
        router = zenoh.open(config)
        stack.callback(router.close)

        def on_token(sample: zenoh.Sample) -> None:
            (withdrawn if sample.kind == zenoh.SampleKind.DELETE else declared).append(time.monotonic())

        router.liveliness().declare_subscriber(KEYS.alive_uav("uav-2"), on_token)
        storage = _client(port, str(files["storage"]))
        stack.callback(storage.close)
        station = _client(port, str(files["station"]))
        stack.callback(station.close)
        reader = Reader()
        storage.declare_subscriber(KEYS.all_uav_states, reader)
        stuck = _spawn("reader", port, files["host-2"])
        procs.append(stuck)

        def kill_left() -> None:
            for p in procs:
                if p.poll() is None:
                    p.kill()

        stack.callback(kill_left)
        assert stuck.stdout is not None and stuck.stdout.readline().strip() == "ready"
        assert wait_until(lambda: bool(declared), timeout_s=20), "host-2's token never reached the router"
        publisher = _spawn("publisher", port, files["host-1"])
        procs.append(publisher)
        assert wait_until(lambda: reader.received() >= 2000, timeout_s=30), "no state reached the storage reader"
        with _stopped(stuck):
            before = reader.received()
            with reader.lock:
                reader.watching = True
            stopped_at = time.monotonic()
            filled = wait_until(
                lambda: (reader.received() - before) * PAYLOAD_BYTES >= FILL_BYTES, timeout_s=FILL_TIMEOUT_S
            )
            answered = _commands(station, commands) if filled else 0  # behind host-2's full state queues
            stopped_s = time.monotonic() - stopped_at
            with reader.lock:
                reader.watching = False
        assert filled, f"only {reader.received() - before} states in {FILL_TIMEOUT_S} s: the bus did not carry them"
        time.sleep(1.0)
        sent = _finish(publisher)["sent"]
        assert wait_until(lambda: reader.received() >= sent, timeout_s=30)
        withdrawn_while_flying = len(withdrawn)  # host-2 withdraws its token itself as it finishes
        withdrawn_after_s = round(withdrawn[0] - stopped_at, 2) if withdrawn else None
        got = _finish(stuck)["received"]
        return {
            "fleet_qos": fleet_qos,
            "commands_while_stopped": commands,
            "commands_answered": answered,
            "command_priority": str(command_client.COMMAND_PRIORITY),
            "sent": sent,
            "storage_received": reader.received(),
            "host2_received": got,
            "host2_stopped_s": round(stopped_s, 2),
            "storage_max_gap_while_stopped_s": round(reader.max_gap_s, 3),
            "host2_token_withdrawn": withdrawn_while_flying,
            "host2_token_withdrawn_after_stop_s": withdrawn_after_s,
        }


def test_a_stopped_host_loses_states_meant_for_it_and_stalls_no_one(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    on = _run(files, fleet_qos=True, commands=10)
    off = _run(files, fleet_qos=False)
    # the station's commands at the UAV states' priority: they queue behind host-2's full state queue
    monkeypatch.setattr(command_client, "COMMAND_PRIORITY", zenoh.Priority.DATA)
    same_queue = _run(files, fleet_qos=True, commands=10)
    print(
        "RESILIENCE "
        + json.dumps(
            {"test": "stopped_consumer_qos", "with_fleet_qos": on, "control": off, "commands_at_data": same_queue}
        )
    )
    # the fleet's QoS: host-2 kept its link (and the station would keep its UAVs), missed states
    # meant for it, and the store lost none
    assert on["host2_token_withdrawn"] == 0, on
    assert on["storage_received"] == on["sent"], on
    assert on["host2_received"] < on["sent"], on
    # the control: the router waited on host-2's full queue and then closed its link
    assert off["host2_token_withdrawn"] >= 1, off
    assert off["storage_received"] == off["sent"], off
    # commands to the stopped host went unanswered and, at a priority of their own (COMMAND_PRIORITY),
    # cost it nothing; at the states' priority they waited behind the full queue and its link was closed
    assert on["commands_answered"] == 0 and same_queue["commands_answered"] == 0
    assert same_queue["host2_token_withdrawn"] >= 1, same_queue


if __name__ == "__main__":
    {"publisher": _role_publisher, "reader": _role_reader}[sys.argv[1]](int(sys.argv[2]), sys.argv[3])
