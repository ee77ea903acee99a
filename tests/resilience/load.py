"""A bounded load of UAV states for the resilience tests (issue 13): valid encoded ``UavState``
samples (the protocol codec, docs/wire.md §3) of many UAV ids at a fixed rate, put over Zenoh with
BLOCK congestion control (never dropped on the way while a subscriber takes them).

In the test process: :func:`state_payload` and :func:`declare_publishers`. As a process of its own,
so that 1000 ids x 10 Hz do not compete for the test's GIL (:class:`LoadProcess`)::

    python -m tests.resilience.load --connect tcp/127.0.0.1:7447 --uavs 1000 --rate-hz 10 --max-ticks 900

UAV ``i`` (0-based) is ``load-{i:04d}``; tick ``k`` puts ``seq = k`` of every UAV, so the published
set is every (id, seq) with seq below the ticks done. On stdout, one JSON object per line:
``{"ready": true}`` once every publisher matches a subscriber, then per tick ``{"tick": k,
"first_ns": ..., "last_ns": ...}`` (UNIX ns just before the tick's first put and just after its
last one). It stops after ``--max-ticks`` ticks (the bound) or at SIGTERM, after the current tick; exit 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import IO, Any

import zenoh

from protocol import ENCODING, Keys, UavState, encode
from protocol.zenoh_config import build_config, has_match

__all__ = ["JsonLines", "LoadProcess", "declare_publishers", "load_ids", "main", "state_payload"]

ROOT = Path(__file__).resolve().parents[2]


def load_ids(n: int) -> list[str]:
    """The ids of a load of ``n`` UAVs (module docstring)."""
    return [f"load-{i:04d}" for i in range(n)]


def state_payload(uav: str, seq: int, rate_hz: float) -> bytes:
    """One valid encoded state of ``uav``: ``seq``, mission time ``seq / rate_hz`` (s), loitering
    still at (300, 0, 120) m ENU, no mission (plausible for the fleet limits, protocol.plausible)."""
    return encode(UavState(
        uav_id=uav, seq=seq, t_s=seq / rate_hz, stamp_ns=time.time_ns(), x_m=300.0, y_m=0.0, z_m=120.0,
        heading_rad=1.57, airspeed_mps=20.0, turn_rate_radps=0.07, vx_mps=0.0, vy_mps=20.0, mode="tracking",
    ))  # fmt: skip


def declare_publishers(session: zenoh.Session, ids: Sequence[str]) -> list[zenoh.Publisher]:
    """One BLOCK publisher per UAV state key of ``ids`` (default prefix)."""
    keys = Keys()
    return [
        session.declare_publisher(
            keys.uav_state(uav), encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK
        )
        for uav in ids
    ]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.resilience.load", description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True, help="router endpoint")
    p.add_argument("--uavs", type=int, required=True)
    p.add_argument("--rate-hz", type=float, required=True)
    p.add_argument("--max-ticks", type=int, required=True, help="the bound: stop after this many ticks")
    p.add_argument("--match-timeout-s", type=float, default=30.0)
    args = p.parse_args(argv)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    ids = load_ids(args.uavs)
    with zenoh.open(build_config(mode="client", connect=[args.connect])) as session:
        pubs = declare_publishers(session, ids)
        end = time.monotonic() + args.match_timeout_s
        while not all(has_match(pub) for pub in pubs):
            if time.monotonic() > end or stop.is_set():
                sys.stderr.write("load: no subscriber matched every publisher\n")
                return 1
            time.sleep(0.05)
        print(json.dumps({"ready": True}), flush=True)
        t0 = time.monotonic()
        for tick in range(args.max_ticks):
            if stop.wait(max(0.0, t0 + tick / args.rate_hz - time.monotonic())):
                break
            first_ns = time.time_ns()
            for uav, pub in zip(ids, pubs, strict=True):
                pub.put(state_payload(uav, tick, args.rate_hz))
            print(json.dumps({"tick": tick, "first_ns": first_ns, "last_ns": time.time_ns()}), flush=True)
        for pub in pubs:
            pub.undeclare()  # type: ignore[no-untyped-call]
    return 0


class JsonLines:
    """A child's stdout of JSON lines (this module's protocol, the storage worker's), read on a thread:
    :attr:`ready` is set by ``{"ready": true}``, every other line is kept (:meth:`lines`, :meth:`latest`)."""

    def __init__(self, stream: IO[str]) -> None:
        self.ready = threading.Event()
        self._lock = threading.Lock()
        self._lines: list[dict[str, Any]] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), name="json-lines", daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            msg = json.loads(line)
            if msg.get("ready"):
                self.ready.set()
            else:
                with self._lock:
                    self._lines.append(msg)

    def lines(self) -> list[dict[str, Any]]:
        """The lines so far (a copy)."""
        with self._lock:
            return list(self._lines)

    def latest(self) -> dict[str, Any]:
        """The last line so far ({} before the first)."""
        with self._lock:
            return self._lines[-1] if self._lines else {}

    def join(self, timeout_s: float) -> None:
        """Wait for the end of the stream (the child's exit)."""
        self._thread.join(timeout_s)


class LoadProcess:
    """:func:`main` as a child process of the test; its tick lines are :attr:`out`'s."""

    def __init__(self, endpoint: str, *, uavs: int, rate_hz: float, max_ticks: int) -> None:
        cmd = [sys.executable, "-m", "tests.resilience.load", "--connect", endpoint, "--uavs", str(uavs),
               "--rate-hz", str(rate_hz), "--max-ticks", str(max_ticks)]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        assert self.proc.stdout is not None
        self.out = JsonLines(self.proc.stdout)
        self.ready = self.out.ready

    def done(self) -> list[dict[str, Any]]:
        """The tick lines so far."""
        return self.out.lines()

    def stop(self, timeout_s: float = 20.0) -> int:
        """SIGTERM (after the current tick), wait for the exit; its status (killed if it hangs)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.out.join(5.0)
        return self.proc.returncode

    def stderr(self) -> str:
        return self.proc.stderr.read() if self.proc.stderr is not None and self.proc.poll() is not None else ""


if __name__ == "__main__":
    raise SystemExit(main())
