"""Benchmark of the whole telemetry pipeline on this machine. Prints one JSON object on stdout.

Against a real ``skyring serve`` (embedded Zenoh router, SQLite in a temporary directory, one
admin token) and one WebSocket client in this process, in one of two modes:

- ``--mode full --uavs N --hosts H``: N vehicles flying the full control laws in H ``skyring
  agent`` processes, in missions of at most ``--per-mission`` UAVs (ring, radius 2000 m, a target
  each, altitudes layered; each mission in one host, or with ``--spread`` over every host) created
  and started through the REST API; ``--bus-auth`` gives every process credentials of its own;
- ``--mode server --rate R``: the server alone, fed by ``--publishers`` synthetic publishers (this
  file with ``--role publisher``): R/10 UAVs at 10 Hz, pre-encoded valid ``UavState`` samples,
  one BLOCK publisher per UAV; each UAV is discovered and goes stale once before the window, so
  one judged stale in it counts against the target. ``--shape`` is how a publisher spaces its
  states: ``even`` (the default) spreads them over the period, one every 1/R s (the worst case:
  Zenoh then carries a few states per batch, and every hop pays its per-batch cost on each);
  ``burst`` sends each UAV's state once per 100 ms period, back to back, as an agent host
  publishes a mission's states after a control tick and as ``../shared/perf-baseline``'s
  publisher does (what ``bench/baseline.py`` compares against).

Over a ``--seconds`` window it reports samples sent (the publishers' own counts) and stored (rows
once ``/metrics`` ``written`` stops growing), lost = sent - stored, the server's received /
dropped / malformed / gaps counters and the writer's max lag, the state frames the WebSocket client
got, publish -> WebSocket latency (frame receipt - each sample's ``stamp_ns``) p50/p99, the CPU of
every process (share of one core) and the server's peak RSS. ``--sweep`` steps the load up
(``--rates`` / ``--sizes``) and reports the highest step that met its target: zero loss, and in
full mode p99 <= 100 ms.

    python bench/pipeline.py --mode full --uavs 2000 --hosts 2 --seconds 30
    python bench/pipeline.py --mode server --rate 40000 --seconds 20
    python bench/pipeline.py --mode server --sweep --rates 20000,40000,60000 --seconds 10

``--no-ws`` (server mode: the ingest path alone), ``--profile FILE`` (``py-spy record --format raw``
of the server; py-spy is not a project dependency), ``--batch-size`` (``SKYRING_WRITER_BATCH_SIZE``).
Not a test: numbers move by +-30 % with other load. Results, dated: docs/capacity.md.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)

CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
TOKEN = "skyring-bench-admin-0123456789abcdef"
PREFIX = "skyring"
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def log(msg: str) -> None:
    sys.stderr.write(f"[pipeline {time.strftime('%H:%M:%S')}] {msg}\n")
    sys.stderr.flush()


# --- processes -------------------------------------------------------------------------------


def cpu_s(pid: int) -> float:
    """utime + stime of a process (s); 0 if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(parts[11]) + int(parts[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * PAGE / 2**20
    except OSError:
        return 0.0


def _children(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(entry.name))
    return sorted(out)


def child_env() -> dict[str, str]:
    """The environment of every process we start: this checkout first on the import path."""
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{path}" if path else str(ROOT), "PYTHONUNBUFFERED": "1"}


class Procs:
    """Processes started by the bench, their logs, and their CPU over a window."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.cpu0: dict[str, float] = {}
        self.t0 = 0.0

    def spawn(
        self, name: str, argv: list[str], env: dict[str, str] | None = None, **kw: Any
    ) -> subprocess.Popen[bytes]:
        logf = (self.workdir / f"{name}.log").open("wb")
        kw.setdefault("stdout", logf)
        proc = subprocess.Popen(argv, stderr=logf, env={**child_env(), **(env or {})}, **kw)
        self.procs[name] = proc
        return proc

    def log_tail(self, name: str, n: int = 3000) -> str:
        p = self.workdir / f"{name}.log"
        return p.read_text(errors="replace")[-n:] if p.exists() else ""

    def _pids(self) -> dict[str, int]:
        """Our processes and their children (the server's storage worker: ``server/ingest_worker``)."""
        pids = {n: p.pid for n, p in self.procs.items()}
        for name, pid in list(pids.items()):
            for k, child in enumerate(_children(pid)):
                pids[f"{name}/child-{k}"] = child
        return pids

    def mark(self) -> None:
        self.t0 = time.monotonic()
        self._marked = self._pids()
        self.cpu0 = {n: cpu_s(pid) for n, pid in self._marked.items()}
        self.cpu0["bench"] = _self_cpu()

    def cpu_shares(self) -> dict[str, float]:
        dt = max(1e-9, time.monotonic() - self.t0)
        out = {}
        for n, pid in getattr(self, "_marked", {}).items():
            try:
                out[n] = round((cpu_s(pid) - self.cpu0.get(n, 0.0)) / dt, 3)
            except OSError:
                out[n] = float("nan")
        out["bench"] = round((_self_cpu() - self.cpu0["bench"]) / dt, 3)
        return out

    def stop(self, name: str, timeout_s: float = 20.0) -> int | None:
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        return proc.returncode

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            with contextlib.suppress(Exception):
                self.stop(name)


def _self_cpu() -> float:
    t = os.times()
    return t.user + t.system


# --- the ground station ------------------------------------------------------------------------


def parse_metrics(text: str) -> dict[str, float]:
    """The ``skyring_*`` samples of a ``/metrics`` page by name (with its labels, if any), without the
    ``skyring_`` prefix."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line.startswith("skyring_"):
            name, _, value = line.rpartition(" ")
            with contextlib.suppress(ValueError):
                out[name.removeprefix("skyring_")] = float(value)
    return out


class Server:
    """One ``skyring serve`` process and an HTTP client of it."""

    def __init__(
        self, procs: Procs, *, batch_size: int | None = None, bus: dict[str, Path] | None = None, gate: bool = True
    ) -> None:
        import httpx

        from protocol.zenoh_config import free_loopback_port

        self.procs = procs
        self.http_port = free_loopback_port()
        self.zenoh_port = free_loopback_port()
        self.db = procs.workdir / "skyring.db"
        self.api_5xx: list[str] = []
        env = {
            "SKYRING_DATABASE_URL": f"sqlite:///{self.db}",
            "SKYRING_ZENOH_LISTEN": json.dumps([self.router]),
            "SKYRING_ADMIN_TOKEN": TOKEN,
        }
        if bus is None:
            env["SKYRING_ZENOH_AUTH"] = "false"
        else:  # docs/operations.md, bus security: the paths of the station's and worker's files
            env["SKYRING_ZENOH_AUTH"] = "true"
            env["SKYRING_ZENOH_CREDENTIALS_FILE"] = str(bus["router"])
            env["SKYRING_ZENOH_STORAGE_CREDENTIALS_FILE"] = str(bus["storage"])
        if batch_size is not None:
            env["SKYRING_WRITER_BATCH_SIZE"] = str(batch_size)
        if not gate:  # docs/plausibility.md: only to measure what the gate costs
            env["SKYRING_PLAUSIBILITY_GATE"] = "false"
        self.proc = procs.spawn(
            "server",
            [sys.executable, "-m", "skyring.cli", "serve", "--port", str(self.http_port), "--log-level", "warning"],
            env=env,
        )
        self.client = httpx.Client(
            base_url=f"http://127.0.0.1:{self.http_port}", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=120.0
        )
        self.ready_after_s = math.nan
        """Wall seconds from spawning ``skyring serve`` to its first ``/readyz`` 200 (issue 16 target 6)."""
        spawned = time.monotonic()
        deadline = spawned + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {procs.log_tail('server')}")
            with contextlib.suppress(httpx.HTTPError):
                if self.client.get("/readyz", timeout=2).status_code == 200:
                    self.ready_after_s = time.monotonic() - spawned
                    return
            time.sleep(0.05)
        raise RuntimeError(f"server not ready in 60 s: {procs.log_tail('server')}")

    @property
    def router(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.http_port}/api/v1/ws?token={TOKEN}"

    def api(self, method: str, path: str, body: Any = None) -> Any:
        """One API call; a 5xx is retried (at most 20 times, counted in :attr:`api_5xx`): under a
        heavy telemetry load the token check's write (last_used_at) can fail with SQLite's
        "database is locked" before the route runs."""
        for attempt in range(21):
            r = self.client.request(method, path, json=body)
            if r.status_code < 500 or attempt == 20:
                break
            self.api_5xx.append(f"{method} {path}: {r.status_code}")
            log(f"{method} {path}: {r.status_code}, retrying")
            time.sleep(0.5)
        if r.status_code >= 400:
            raise RuntimeError(f"{method} {path}: {r.status_code} {r.text[:500]}")
        return r.json() if r.content else None

    def metrics(self) -> dict[str, float]:
        return parse_metrics(self.client.get("/metrics", timeout=10).text)

    def wait_written(self, expect_at_least: int, timeout_s: float = 120.0) -> dict[str, float]:
        """Poll /metrics until ``written`` stops growing (and the queue is empty)."""
        deadline = time.monotonic() + timeout_s
        last = -1.0
        stable = 0
        m = self.metrics()
        while time.monotonic() < deadline:
            m = self.metrics()
            w = m.get("telemetry_written_total", 0.0)
            done = m.get("telemetry_queue_depth", 0.0) == 0 and w + m.get("telemetry_dropped_total", 0) >= min(
                expect_at_least, m.get("telemetry_received_total", 0.0) - m.get("telemetry_malformed_total", 0.0)
            )
            stable = stable + 1 if (w == last and done) else 0
            if stable >= 3:
                break
            last = w
            time.sleep(0.5)
        return m

    def wait_uavs(self, n: int, timeout_s: float, link: str | None = None) -> None:
        """Until the fleet registry knows ``n`` UAVs (their discovery events are behind us), or has
        ``n`` with that ``link`` state."""
        deadline = time.monotonic() + timeout_s
        prefix = "uavs{" if link is None else f'uavs{{link="{link}"}}'
        while time.monotonic() < deadline:
            m = self.metrics()
            known = sum(v for k, v in m.items() if k.startswith(prefix))
            if known >= n:
                return
            time.sleep(0.5)
        raise RuntimeError(f"the server did not judge {n} UAVs {link or 'known'} within {timeout_s} s")

    def _read(self, sql: str, params: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
        """Rows of one query on the server's SQLite file, opened read-only."""
        con = sqlite3.connect(f"file:{self.db}?mode=ro", uri=True, timeout=30)
        try:
            return con.execute(sql, params).fetchall()
        finally:
            con.close()

    def stored_rows(self) -> dict[str, int]:
        rows = self._read("SELECT mission_id, count(*) FROM telemetry GROUP BY mission_id")
        return {str(m): int(n) for m, n in rows}

    def stale_span_s(self, since_ns: int, until_ns: int) -> list[float] | None:
        """[first, last] ``uav.stale`` event of the window, in seconds after ``since_ns``; None if none."""
        ((lo, hi),) = self._read(
            "SELECT min(stamp_ns), max(stamp_ns) FROM events WHERE type = 'uav.stale' AND stamp_ns BETWEEN ? AND ?",
            (since_ns, until_ns),
        )
        return None if lo is None else [round((lo - since_ns) * 1e-9, 2), round((hi - since_ns) * 1e-9, 2)]

    def event_counts(self, since_ns: int | None = None, until_ns: int | None = None) -> dict[str, int]:
        """Stored events by type; only those stamped in ``[since_ns, until_ns]`` (UNIX ns) if given."""
        lo, hi = since_ns if since_ns is not None else 0, until_ns if until_ns is not None else 2**63 - 1
        rows = self._read("SELECT type, count(*) FROM events WHERE stamp_ns BETWEEN ? AND ? GROUP BY type", (lo, hi))
        return {str(t): int(n) for t, n in rows}


# --- the WebSocket client ----------------------------------------------------------------------


class WsClient:
    """One WebSocket client (its own thread and event loop) subscribed to ``state`` of missions.

    For every sample of every ``state`` frame it records receipt time minus ``stamp_ns``
    (publish -> WebSocket latency, same clock: everything is on this machine)."""

    def __init__(self, url: str, missions: list[str]) -> None:
        self.url = url
        self.missions = missions
        self.latencies_ms: list[float] = []
        self.frames = 0
        self.frames_by_mission: dict[str, int] = {}
        self.samples = 0
        self.dropped = 0
        self.errors: list[str] = []
        self.recording = False
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), name="bench-ws", daemon=True)
        self._thread.start()

    async def _main(self) -> None:
        import msgspec
        import websockets

        decoder = msgspec.json.Decoder()
        try:
            async with websockets.connect(self.url, max_size=64 * 2**20, open_timeout=20) as ws:
                for m in self.missions:
                    await ws.send(
                        json.dumps({"op": "subscribe", "mission_id": m, "channels": ["state"], "max_rate_hz": 10})
                    )
                self.subscribed.set()
                while not self._stop.is_set():
                    try:
                        raw = await asyncio.wait_for(ws.recv(), timeout=0.5)
                    except TimeoutError:
                        continue
                    now = time.time_ns()
                    msg = decoder.decode(raw)
                    op = msg.get("op")
                    if op == "state":
                        if self.recording:  # frames of the window only, like the samples
                            self.frames += 1
                            mission = str(msg.get("mission_id"))
                            self.frames_by_mission[mission] = self.frames_by_mission.get(mission, 0) + 1
                            samples = msg["samples"]
                            self.samples += len(samples)
                            self.latencies_ms.extend((now - s["stamp_ns"]) * 1e-6 for s in samples)
                    elif op == "dropped":
                        self.dropped += int(msg.get("count", 0))
                    elif op == "error":
                        self.errors.append(str(msg.get("detail"))[:200])
        except Exception as e:  # reported in the results, never fatal to the bench
            self.errors.append(f"{type(e).__name__}: {e}")
        finally:
            self.subscribed.set()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def summary(self, window_s: float) -> dict[str, Any]:
        lat = sorted(self.latencies_ms)
        return {
            "frames": self.frames,
            "frames_per_s": round(self.frames / window_s, 1) if window_s > 0 else None,
            "frames_per_s_per_subscription_max": (
                round(max(self.frames_by_mission.values()) / window_s, 1)
                if window_s > 0 and self.frames_by_mission
                else None
            ),
            "samples": self.samples,
            "latency_ms_p50": _pct(lat, 0.50),
            "latency_ms_p99": _pct(lat, 0.99),
            "latency_ms_max": round(lat[-1], 1) if lat else None,
            "dropped": self.dropped,
            "errors": self.errors[:5],
        }


def _pct(sorted_values: list[float], q: float) -> float | None:
    if not sorted_values:
        return None
    return round(sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))], 1)


def run_ws_counter(args: argparse.Namespace) -> int:
    """``--role ws-counter``: ``--clients`` WebSocket clients in this process, each subscribed to the
    ``state`` channel of ``--mission-id`` at 10 Hz, counting the frames and bytes they get without
    parsing them (as ``../shared/perf-baseline``'s clients do) until a line on stdin; then prints
    ``{"clients", "frames", "bytes", "min_client_frames", "errors"}``."""
    import websockets

    async def main() -> dict[str, Any]:
        frames, sizes, errors = [0] * args.clients, [0] * args.clients, []
        ready = [asyncio.Event() for _ in range(args.clients)]
        counting = asyncio.Event()

        async def one(i: int) -> None:
            try:
                async with websockets.connect(args.connect, max_size=64 * 2**20, open_timeout=20) as ws:
                    sub = {"op": "subscribe", "mission_id": args.mission_id, "channels": ["state"], "max_rate_hz": 10}
                    await ws.send(json.dumps(sub))
                    ready[i].set()
                    async for raw in ws:
                        if counting.is_set():
                            frames[i] += 1
                            sizes[i] += len(raw)
            except Exception as e:  # reported, never fatal
                errors.append(f"{type(e).__name__}: {e}"[:200])
                ready[i].set()

        tasks = [asyncio.create_task(one(i)) for i in range(args.clients)]
        await asyncio.gather(*(r.wait() for r in ready))
        print(json.dumps({"ready": args.clients}), flush=True)
        loop = asyncio.get_running_loop()
        go = await loop.run_in_executor(None, sys.stdin.readline)
        if go.strip() == "go":
            counting.set()
            await loop.run_in_executor(None, sys.stdin.readline)
        counting.clear()
        for t in tasks:
            t.cancel()
        return {
            "clients": args.clients, "frames": sum(frames), "bytes": sum(sizes),
            "min_client_frames": min(frames), "errors": errors[:5],
        }  # fmt: skip

    print(json.dumps(asyncio.run(main())), flush=True)
    return 0


# --- synthetic publisher (a child process: --role publisher) -----------------------------------

_SEQ, _STAMP, _T = 987654321, 1234567890123456789, 1234.5


def payload_parts(uav_id: str, mission_id: str, slot: int) -> tuple[bytes, bytes, bytes, bytes]:
    """A valid encoded UavState cut around ``seq``, ``t_s`` and ``stamp_ns`` (in field order)."""
    from protocol import UavState, encode

    state = UavState(
        uav_id=uav_id, seq=_SEQ, t_s=_T, stamp_ns=_STAMP, x_m=2000.0 + slot, y_m=-120.5, z_m=120.0, heading_rad=1.5,
        airspeed_mps=20.0, turn_rate_radps=0.01, vx_mps=-6.5, vy_mps=19.1, mode="tracking", mission_id=mission_id,
        slot=slot, estimate_x_mps=0.0, estimate_y_mps=0.0, range_m=2000.0, bearing_rad=0.5,
    )  # fmt: skip
    data = encode(state)
    a, rest = data.split(b'"seq":%d' % _SEQ)
    b, rest = rest.split(b'"t_s":%r' % _T)
    c, d = rest.split(b'"stamp_ns":%d' % _STAMP)
    return a + b'"seq":', b + b'"t_s":', c + b'"stamp_ns":', d


def due_count(elapsed_s: float, rate: float, n: int, total: int, shape: str) -> int:
    """States a publisher of ``n`` UAVs at ``rate`` states/s should have sent ``elapsed_s`` into its
    window (at most ``total``): ``even``, one every 1/rate s, the first at once; ``burst``, all ``n``
    at the start of each period of n/rate s (module docstring)."""
    if shape == "burst":
        return min(total, (int(elapsed_s * rate / n) + 1) * n)
    if shape == "even":
        return min(total, int(elapsed_s * rate) + 1)
    raise ValueError(f"unknown shape {shape!r} (even or burst)")


def run_publisher(args: argparse.Namespace) -> int:
    import zenoh

    from protocol import ENCODING, Keys, decode, has_match
    from protocol.messages import UavState
    from protocol.zenoh_config import build_config

    keys = Keys(PREFIX)
    ids = [f"{args.id_prefix}-{i}" for i in range(args.uavs)]
    parts = [payload_parts(u, args.mission_id, i) for i, u in enumerate(ids)]
    a, b, c, d = parts[0]
    decode(a + b"0" + b + b"0.0" + c + b"1" + d, UavState)  # the splice is valid
    session = zenoh.open(build_config(mode="peer", connect=[args.connect], credentials=args.credentials))
    block = zenoh.CongestionControl.BLOCK
    pubs = [session.declare_publisher(keys.uav_state(u), encoding=ENCODING, congestion_control=block) for u in ids]
    # as an agent host does: a UAV joins the station's fleet through its liveliness token (docs/plausibility.md)
    tokens = [session.liveliness().declare_token(keys.alive_uav(u)) for u in ids]
    deadline = time.monotonic() + 30
    while not has_match(pubs[0]) and time.monotonic() < deadline:
        time.sleep(0.02)
    # Warm-up: seq 0 of every UAV (the ground station discovers them: one event each), then wait for "go".
    t_ns = time.time_ns()
    for i, (a, b, c, d) in enumerate(parts):
        pubs[i].put(b"".join((a, b"0", b, b"0.0", c, str(t_ns).encode(), d)))
    print(json.dumps({"ready": len(ids)}), flush=True)
    if sys.stdin.readline().strip() != "go":
        return 1
    n = len(ids)
    rate = args.rate
    total = int(rate * args.seconds)
    sent = 0
    max_behind = 0.0
    cpu0 = _self_cpu()
    t0 = time.monotonic()
    end = t0 + args.seconds + 30.0  # hard stop: BLOCK could stall us
    tns = time.time_ns
    while sent < total:
        now = time.monotonic()
        if now > end:
            break
        due = due_count(now - t0, rate, n, total, args.shape)
        if due <= sent:
            time.sleep(min(0.002, (sent - due + 1) / rate))
            continue
        max_behind = max(max_behind, (due - sent) / rate)
        t_b = repr(round(now - t0, 3)).encode()
        for j in range(sent, due):
            seq, i = divmod(j + n, n)
            a, b, c, d = parts[i]
            pubs[i].put(b"".join((a, str(seq).encode(), b, t_b, c, str(tns()).encode(), d)))
        sent = due
    elapsed = time.monotonic() - t0
    cpu = (_self_cpu() - cpu0) / elapsed
    for p in pubs:
        p.undeclare()  # type: ignore[no-untyped-call]
    for tok in tokens:
        tok.undeclare()  # type: ignore[no-untyped-call]
    session.close()  # type: ignore[no-untyped-call]
    print(
        json.dumps(
            {
                "sent": sent + n,  # with the warm-up's seq 0
                "uavs": n,
                "elapsed_s": round(elapsed, 3),
                "max_behind_s": round(max_behind, 3),
                "cpu_share_of_one_core": round(cpu, 3),
            }
        )
    )
    return 0


# --- server-only mode --------------------------------------------------------------------------


def small_spec(name: str) -> dict[str, Any]:
    from protocol.presets import load_preset

    spec = load_preset("paper-4uav-ring").model_dump(mode="json")
    spec["name"] = name
    return spec


STALE_SETTLE_S = 1.0
"""Server mode: wait after every synthetic UAV, silent since its seq 0, has been judged lost (their
stale and lost events are stored before the window, not in it)."""


def start_profiler(procs: Procs, server: Server, out: str | None, seconds: float) -> None:
    """``py-spy record`` of the server and its storage worker over the window into ``out`` (raw stacks), if asked."""
    if out is None:
        return
    spy = Path(sys.executable).with_name("py-spy")
    argv = [str(spy), "record", "--format", "raw", "--threads", "--rate", "200", "--nonblocking", "--subprocesses"]
    argv += ["-o", out]
    procs.spawn("py-spy", [*argv, "-d", str(max(1, int(seconds) - 1)), "-p", str(server.proc.pid)])


def bus_files(workdir: Path, per: list[int]) -> dict[str, Path]:
    """Bus credentials (protocol.bus_auth) for the station (its embedded router), its storage
    worker and one agent identity per publisher owning its UAVs' keys (``s{k}-{i}``)."""
    from protocol.bus_auth import Identity, issue

    ids = [Identity("router", "router"), Identity("storage", "storage")]
    ids += [Identity(f"pub-{k}", "agent", uav_ids=tuple(f"s{k}-{i}" for i in range(n))) for k, n in enumerate(per)]
    return issue(workdir / "bus", ids)


def run_server(
    rate: int,
    seconds: float,
    publishers: int,
    batch_size: int | None,
    profile: str | None = None,
    with_ws: bool = True,
    bus_auth: bool = False,
    gate: bool = True,
    before_window: Callable[[], None] | None = None,
    shape: str = "even",
    extra_ws: int = 0,
) -> dict[str, Any]:
    """One server-mode run (module docstring). ``before_window``: called once the fleet is warm, just
    before the window opens (bench/trust.py lines up two runs with it). ``extra_ws``: that many more
    WebSocket clients on the mission's states, in a process of their own that only counts frames."""
    uavs_total = max(publishers, round(rate / 10))
    per = [uavs_total // publishers + (1 if k < uavs_total % publishers else 0) for k in range(publishers)]
    with tempfile.TemporaryDirectory(prefix="skyring-pipeline-") as tmp:
        procs = Procs(Path(tmp))
        ws: WsClient | None = None
        bus = bus_files(Path(tmp), per) if bus_auth else None
        try:
            server = Server(procs, batch_size=batch_size, bus=bus, gate=gate)
            mission = server.api("POST", "/api/v1/missions", small_spec("bench-synthetic"))["id"]
            if with_ws:
                ws = WsClient(server.ws_url, [mission])
                ws.subscribed.wait(20)
            counter = None
            if extra_ws:
                counter = procs.spawn(
                    "ws-counter",
                    [sys.executable, str(Path(__file__).resolve()), "--role", "ws-counter", "--connect", server.ws_url,
                     "--mission-id", mission, "--clients", str(extra_ws)],
                    stdout=subprocess.PIPE, stdin=subprocess.PIPE,
                )  # fmt: skip
                assert counter.stdout is not None
                if not counter.stdout.readline():
                    raise RuntimeError(f"the WebSocket counter failed: {procs.log_tail('ws-counter')}")
            for k in range(publishers):
                procs.spawn(
                    f"publisher-{k}",
                    [sys.executable, str(Path(__file__).resolve()), "--role", "publisher", "--connect", server.router,
                     "--uavs", str(per[k]), "--rate", str(rate * per[k] / uavs_total), "--seconds", str(seconds),
                     "--mission-id", mission, "--id-prefix", f"s{k}", "--shape", shape,
                     *(["--credentials", str(bus[f"pub-{k}"])] if bus else [])],
                    stdout=subprocess.PIPE, stdin=subprocess.PIPE,
                )  # fmt: skip
            for k in range(publishers):  # every publisher has sent seq 0 of its UAVs
                p = procs.procs[f"publisher-{k}"]
                assert p.stdout is not None
                if not p.stdout.readline():
                    raise RuntimeError(f"publisher-{k} failed: {procs.log_tail(f'publisher-{k}')}")
            server.wait_uavs(uavs_total, 120.0)
            # Every UAV has been silent since its seq 0: let the server judge them all stale and lost now,
            # so a uav.stale or uav.lost in the window is the pipeline's doing, not the warm-up's.
            server.wait_uavs(uavs_total, 60.0, link="lost")
            time.sleep(STALE_SETTLE_S)
            if before_window is not None:
                before_window()
            log(f"server mode: {rate}/s from {uavs_total} UAVs in {publishers} publisher(s) for {seconds} s")
            start_profiler(procs, server, profile, seconds)
            procs.mark()
            window_ns = time.time_ns()
            if ws is not None:
                ws.recording = True
            for k in range(publishers):
                stdin = procs.procs[f"publisher-{k}"].stdin
                assert stdin is not None
                stdin.write(b"go\n")
                stdin.flush()
            if counter is not None:
                assert counter.stdin is not None
                counter.stdin.write(b"go\n")
                counter.stdin.flush()
            peak_rss = 0.0
            outs = []
            for k in range(publishers):
                p = procs.procs[f"publisher-{k}"]
                while p.poll() is None and time.monotonic() - procs.t0 < seconds + 60:
                    peak_rss = max(peak_rss, rss_mb(server.proc.pid))
                    time.sleep(0.5)
                out, _ = p.communicate(timeout=60)
                lines = out.decode().strip().splitlines()
                if not lines:
                    raise RuntimeError(f"publisher-{k} printed nothing: {procs.log_tail(f'publisher-{k}')}")
                outs.append(json.loads(lines[-1]))
            window = time.monotonic() - procs.t0
            # the publishers' sending, not their exit (their tokens go then, and their UAVs are lost)
            window_end_ns = window_ns + round(max(o["elapsed_s"] for o in outs) * 1e9)
            cpu = procs.cpu_shares()
            for k, o in enumerate(outs):  # gone by now: their own account of their CPU
                cpu[f"publisher-{k}"] = o["cpu_share_of_one_core"]
            if ws is not None:
                ws.recording = False
            extra: dict[str, Any] | None = None
            if counter is not None:
                out, _ = counter.communicate(b"stop\n", timeout=60)
                lines = out.decode().strip().splitlines()
                extra = json.loads(lines[-1]) if lines else {"errors": [procs.log_tail("ws-counter")]}
            sent = sum(o["sent"] for o in outs)
            m = server.wait_written(sent)
            stored = server.stored_rows().get(mission, 0)
            return {
                "mode": "server",
                "rate_target_per_s": rate,
                "uavs": uavs_total,
                "publishers": publishers,
                "shape": shape,
                "seconds": seconds,
                "bus_auth": bus_auth,
                "plausibility_gate": gate,
                "server_ready_s": round(server.ready_after_s, 2),
                "sent": sent,
                "sent_per_s": round(sent / max(o["elapsed_s"] for o in outs)),
                "publisher_max_behind_s": max(o["max_behind_s"] for o in outs),
                **_server_side(m, sent, stored),
                "cpu_share_of_one_core": cpu,
                "server_rss_mb_peak": round(max(peak_rss, rss_mb(server.proc.pid)), 1),
                "websocket": ws.summary(window) if ws is not None else None,
                "extra_websockets": extra,
                "events_stored": server.event_counts(),
                "events_in_window": server.event_counts(window_ns, window_end_ns),
                "stale_in_window_s": server.stale_span_s(window_ns, window_end_ns),
            }
        except Exception as e:
            raise RuntimeError(f"{e}\n--- server log ---\n{procs.log_tail('server', 6000)}") from e
        finally:
            if ws is not None:
                ws.stop()
            procs.stop_all()


def _server_side(m: dict[str, float], sent: int, stored: int) -> dict[str, Any]:
    return {
        "received": int(m.get("telemetry_received_total", 0) - m.get("telemetry_malformed_total", 0)),
        "stored": stored,
        "lost": sent - stored,
        "dropped": int(m.get("telemetry_dropped_total", 0)),
        "malformed": int(m.get("telemetry_malformed_total", 0)),
        "gaps": int(m.get("telemetry_gaps_total", 0)),
        "write_errors": int(m.get("telemetry_write_errors_total", 0)),
        "batches": int(m.get("telemetry_batches_total", 0)),
        "ingest_max_lag_s": round(m.get("telemetry_max_lag_seconds", 0.0), 3),
        "manager_tick_max_s": round(m.get("manager_tick_max_seconds", 0.0), 3),
        "quarantined": int(sum(v for k, v in m.items() if k.startswith("states_quarantined_total{"))),
    }


# --- full-system mode --------------------------------------------------------------------------


def fleet_specs(n: int, per_mission: int) -> list[dict[str, Any]]:
    """Ring missions of at most ``per_mission`` UAVs: standoff 2000 m, targets 20 km apart,
    UAVs evenly spread on a 2300 m circle (> 50 m apart), one altitude layer per mission."""
    k = math.ceil(n / per_mission)
    specs = []
    for m in range(k):
        size = n // k + (1 if m < n % k else 0)
        cx, cy = 20_000.0 * (m % 5), 20_000.0 * (m // 5)
        uavs = []
        for i in range(size):
            a = 2 * math.pi * i / size
            uavs.append(
                {
                    "id": f"m{m}-u{i}",
                    "position_m": [cx + 2300.0 * math.cos(a), cy + 2300.0 * math.sin(a)],
                    "heading_rad": a + math.pi / 2,
                    "altitude_m": 100.0 + 20.0 * m,
                }
            )
        spec = small_spec(f"bench-m{m}")
        spec.update(standoff_radius_m=2000.0, target={"position_m": [cx, cy], "velocity_mps": [0, 0]}, uavs=uavs)
        specs.append(spec)
    return specs


def agent_stats(session: Any, host: str) -> dict[str, Any] | None:
    for _ in range(5):
        for r in session.get(f"{PREFIX}/agent/{host}/stats", timeout=5.0):
            if r.ok is not None:
                return dict(json.loads(r.ok.payload.to_bytes()))
        time.sleep(0.2)
    return None


def full_bus_files(workdir: Path, places: dict[str, list[str]]) -> dict[str, Path]:
    """Bus credentials for a full-mode run: the station's embedded router, its storage worker, the
    bench's own observer (a ``station`` identity: it asks the hosts for their stats) and one agent
    identity per host owning the UAVs of its placement (``places``: host -> UAV ids)."""
    from protocol.bus_auth import Identity, issue

    ids = [Identity("router", "router"), Identity("storage", "storage"), Identity("station", "station")]
    ids += [Identity(h, "agent", uav_ids=tuple(u), host_id=h) for h, u in places.items()]
    return issue(workdir / "bus", ids)


def placements(specs: list[dict[str, Any]], hosts: int, *, spread: bool = False) -> list[list[dict[str, Any]]]:
    """The UAVs (spec entries) each of ``hosts`` hosts flies: whole missions, mission ``k`` on host
    ``k % hosts``; or with ``spread`` the ``i``-th UAV of every mission on host ``i % hosts`` (each
    ring's neighbours then on the other host: their states cross the bus, as in bench/soak.py)."""
    if spread:
        return [[u for s in specs for i, u in enumerate(s["uavs"]) if i % hosts == h] for h in range(hosts)]
    return [[u for k, s in enumerate(specs) if k % hosts == h for u in s["uavs"]] for h in range(hosts)]


def run_full(
    n: int,
    hosts: int,
    seconds: float,
    per_mission: int,
    batch_size: int | None,
    bus_auth: bool = False,
    spread: bool = False,
) -> dict[str, Any]:
    """One full-mode run (module docstring); ``bus_auth``: every process with credentials of its own
    (as ``skyring demo`` runs them), else an open bus; ``spread``: :func:`placements`."""
    import zenoh

    from protocol.mission import MissionSpec
    from protocol.zenoh_config import build_config

    specs = fleet_specs(n, per_mission)
    for s in specs:
        MissionSpec.model_validate(s)
    with tempfile.TemporaryDirectory(prefix="skyring-pipeline-") as tmp:
        procs = Procs(Path(tmp))
        ws: WsClient | None = None
        session: Any = None
        try:
            # One placement spec per host holding its UAVs (the agent places them; the missions' own
            # specs come with the assignments).
            host_ids = [f"bench-host-{h + 1}" for h in range(hosts)]
            places = {h: p for h, p in zip(host_ids, placements(specs, hosts, spread=spread), strict=True) if p}
            bus = full_bus_files(Path(tmp), {h: [u["id"] for u in p] for h, p in places.items()}) if bus_auth else None
            server = Server(procs, batch_size=batch_size, bus=bus)
            for host, mine in places.items():
                place = dict(specs[0], name=f"place-{host}", uavs=mine)
                path = Path(tmp) / f"{host}.json"
                path.write_text(json.dumps(place))
                creds = ["--credentials", str(bus[host])] if bus is not None else ["--insecure-bus"]
                procs.spawn(
                    host,
                    [sys.executable, "-m", "skyring.cli", "agent", "--from-spec", str(path), "--host-id", host,
                     "--connect", server.router, *creds],
                )  # fmt: skip
            t = time.monotonic()
            want = {u["id"] for s in specs for u in s["uavs"]}
            while time.monotonic() - t < 300:
                uavs = server.api("GET", "/api/v1/uavs")["uavs"]
                if want <= {u["uav_id"] for u in uavs if u.get("link") == "active"}:
                    break
                time.sleep(1.0)
            else:
                raise RuntimeError("agents not all active within 300 s")
            log(f"full mode: {n} UAVs active in {time.monotonic() - t:.1f} s")
            missions = []
            t = time.monotonic()
            procs.mark()  # CPU while missions start (reported if a start fails; marked again for the window)
            for s in specs:
                mid = server.api("POST", "/api/v1/missions", s)["id"]
                t_start = time.monotonic()
                try:
                    server.api("POST", f"/api/v1/missions/{mid}/start", {"time_scale": 1})
                except Exception as e:
                    flying = sum(len(x["uavs"]) for x in specs[: len(missions)])
                    raise RuntimeError(
                        f"starting mission {len(missions) + 1} of {len(specs)} ({len(s['uavs'])} UAVs) failed after "
                        f"{time.monotonic() - t_start:.1f} s: {e}; {flying} UAVs flying; "
                        f"CPU shares since the first start: {procs.cpu_shares()}"
                    ) from e
                missions.append(mid)
                log(f"started {mid} ({len(s['uavs'])} UAVs) in {time.monotonic() - t_start:.1f} s, "
                    f"{time.monotonic() - t:.1f} s since the first")  # fmt: skip
            start_s = time.monotonic() - t
            ws = WsClient(server.ws_url, missions)
            ws.subscribed.wait(20)
            session = zenoh.open(
                build_config(
                    mode="client", connect=[server.router], credentials=bus["station"] if bus is not None else None
                )
            )
            time.sleep(3.0)  # warm-up: neighbour links, first frames
            a = {h: agent_stats(session, h) for h in host_ids if h in procs.procs}
            stats_a = time.monotonic()  # the neighbour counts' own window: between the two stats replies
            m_a = server.metrics()
            stored_a = server.stored_rows()
            procs.mark()
            window_ns = time.time_ns()
            ws.recording = True
            peak_rss = 0.0
            while time.monotonic() - procs.t0 < seconds:
                peak_rss = max(peak_rss, rss_mb(server.proc.pid))
                time.sleep(0.5)
            window = time.monotonic() - procs.t0
            window_end_ns = time.time_ns()
            cpu = procs.cpu_shares()
            m_b = server.metrics()
            b = {h: agent_stats(session, h) for h in a}
            stats_s = time.monotonic() - stats_a
            ws.recording = False
            # Stop the hosts: their final JSON line on stderr has the total "published". A count
            # that is missing fails the run (issue 16 target 5): it must never count as 0.
            published: dict[str, int | None] = {}
            for h in a:
                procs.stop(h)
                published[h] = _final_published(procs.log_tail(h, 20000))
            sent = sum(require_counts("published (the host's final stats line)", published).values())
            m = server.wait_written(sent)
            stored_rows = server.stored_rows()
            stored = sum(stored_rows.get(mid, 0) for mid in missions) + stored_rows.get("None", 0)
            ticks = require_counts("ticks", {h: _window_delta(a[h], b[h], "ticks") for h in a})
            missed = require_counts("missed_ticks", {h: _window_delta(a[h], b[h], "missed_ticks") for h in a})
            pub_rate = sum(require_counts("published", {h: _window_delta(a[h], b[h], "published") for h in a}).values())
            pub_rate /= window
            out = {
                "mode": "full",
                "uavs": n,
                "hosts": hosts,
                "bus_auth": bus_auth,
                "spread": spread,
                "missions": len(missions),
                "seconds": seconds,
                "mission_start_s": round(start_s, 1),
                "server_ready_s": round(server.ready_after_s, 2),
                "sent": sent,
                "sent_per_s_in_window": round(pub_rate),
                **_server_side(m, sent, stored),
                "received_per_s_in_window": round(
                    (m_b.get("telemetry_received_total", 0) - m_a.get("telemetry_received_total", 0)) / window
                ),
                "ticks_per_s": {h: round(v / window) for h, v in ticks.items()},
                "missed_ticks": missed,
                "neighbour_states": {h: neighbour_delivery(a[h], b[h], stats_s) for h in a},
                "cpu_share_of_one_core": cpu,
                "server_rss_mb_peak": round(max(peak_rss, rss_mb(server.proc.pid)), 1),
                "websocket": ws.summary(window),
                "events_stored": server.event_counts(),
                "events_in_window": server.event_counts(window_ns, window_end_ns),
                "stale_in_window_s": server.stale_span_s(window_ns, window_end_ns),
                "api_5xx_retried": server.api_5xx,
                "stored_before_window": sum(stored_a.values()),
            }
            return out
        except Exception as e:
            raise RuntimeError(f"{e}\n--- server log ---\n{procs.log_tail('server', 6000)}") from e
        finally:
            if ws is not None:
                ws.stop()
            if session is not None:
                session.close()
            procs.stop_all()


class MissingCount(RuntimeError):
    """A process's count the bench needs is missing: the run cannot say what was lost."""


def require_counts(what: str, counts: dict[str, int | None]) -> dict[str, int]:
    """``counts`` by process, or :class:`MissingCount` naming every process whose count is None
    (a host killed after the SIGTERM timeout prints no final count: issue 16 target 5)."""
    missing = sorted(name for name, v in counts.items() if v is None)
    if missing:
        raise MissingCount(f"no {what} count from {', '.join(missing)}: the run cannot account for its samples")
    return {name: v for name, v in counts.items() if v is not None}


def _final_published(text: str) -> int | None:
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{") and '"published"' in line:
            with contextlib.suppress(ValueError):
                return int(json.loads(line)["published"])
    return None


def neighbour_delivery(a: dict[str, Any] | None, b: dict[str, Any] | None, window_s: float) -> dict[str, Any] | None:
    """How many of their neighbours' states the vehicles of one host got in the window, from two of
    its stats replies (``vehicles.*.received``: per key read): per vehicle and neighbour key, the
    states received per second over the publishers' 10 Hz (1.0: every one), as median and worst
    (lowest), and the vehicles ``degraded`` at the end. None without both replies."""
    if a is None or b is None or window_s <= 0:
        return None
    ratios = []
    for uid, now in b.get("vehicles", {}).items():
        before = a.get("vehicles", {}).get(uid, {}).get("received", {})
        for key, count in now.get("received", {}).items():
            if key.startswith(f"{PREFIX}/uav/") and key in before:
                ratios.append((count - before[key]) / window_s / 10.0)
    ratios.sort()
    return {
        "links": len(ratios),
        "median": round(ratios[len(ratios) // 2], 3) if ratios else None,
        "worst": round(ratios[0], 3) if ratios else None,
        "degraded_at_end": sum(1 for v in b.get("vehicles", {}).values() if v.get("degraded")),
    }


def _window_delta(a: dict[str, Any] | None, b: dict[str, Any] | None, key: str) -> int | None:
    if a is None or b is None or key not in a or key not in b:
        return None
    return int(b[key]) - int(a[key])


# --- main ----------------------------------------------------------------------------------


def meets(row: dict[str, Any]) -> bool:
    ok = row.get("lost") == 0 and row.get("dropped") == 0 and row.get("gaps") == 0
    in_window = row.get("events_in_window") or {}
    ok = ok and not in_window.get("uav.stale") and not in_window.get("uav.lost")  # the fleet view kept up
    if row["mode"] == "full":
        p99 = row["websocket"].get("latency_ms_p99")
        ok = ok and p99 is not None and p99 <= 100.0
        ok = ok and all(v == 0 for v in row["missed_ticks"].values())  # the hosts kept their 10 Hz
    else:
        ok = ok and row["sent_per_s"] >= 0.97 * row["rate_target_per_s"]
    return bool(ok)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("full", "server"), default="server")
    ap.add_argument("--uavs", type=int, default=2000, help="full: vehicles")
    ap.add_argument("--hosts", type=int, default=2, help="full: agent host processes")
    ap.add_argument("--per-mission", type=int, default=200, help="full: UAVs per mission at most")
    ap.add_argument("--spread", action="store_true", help="full: each mission's UAVs over every host (placements)")
    ap.add_argument("--rate", type=float, default=40_000, help="server: samples/s")
    ap.add_argument("--publishers", type=int, default=1, help="server: publisher processes")
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window, s (at most 600)")
    ap.add_argument("--batch-size", type=int, default=None, help="SKYRING_WRITER_BATCH_SIZE of the server")
    ap.add_argument("--profile", help="server mode: py-spy the server over the window into this file (collapsed)")
    ap.add_argument(
        "--shape", choices=("even", "burst"), default="even", help="server: publishers' spacing (module docstring)"
    )
    ap.add_argument("--extra-ws", type=int, default=0, help="server: more WebSocket clients that only count frames")
    ap.add_argument("--no-ws", action="store_true", help="server mode: no WebSocket client (the ingest path alone)")
    ap.add_argument("--bus-auth", action="store_true", help="the authenticated bus (docs/operations.md)")
    ap.add_argument(
        "--gate-off", action="store_true", help="server mode: SKYRING_PLAUSIBILITY_GATE=false (bench/trust.py)"
    )
    ap.add_argument("--sweep", action="store_true", help="bounded steps of increasing load")
    ap.add_argument("--rates", default="20000,40000,60000,80000", help="server sweep rates")
    ap.add_argument("--sizes", default="500,1000,2000", help="full sweep sizes")
    ap.add_argument("--stop-after-failures", type=int, default=1, help="sweep: stop after this many failed steps")
    # child role
    ap.add_argument("--role", choices=("bench", "publisher", "ws-counter"), default="bench", help=argparse.SUPPRESS)
    ap.add_argument("--clients", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    ap.add_argument("--mission-id", help=argparse.SUPPRESS)
    ap.add_argument("--id-prefix", default="s0", help=argparse.SUPPRESS)
    ap.add_argument("--credentials", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == "publisher":
        return run_publisher(args)
    if args.role == "ws-counter":
        return run_ws_counter(args)
    if not 0 < args.seconds <= 600:
        ap.error("--seconds must be in (0, 600]")

    import server

    log(f"server package: {server.__file__}")
    run: Callable[[int], dict[str, Any]]
    if args.mode == "server":
        steps = [int(r) for r in args.rates.split(",")] if args.sweep else [round(args.rate)]

        def run(x: int) -> dict[str, Any]:
            return run_server(
                x, args.seconds, args.publishers, args.batch_size, args.profile, not args.no_ws, args.bus_auth,
                not args.gate_off, shape=args.shape, extra_ws=args.extra_ws,
            )  # fmt: skip
    else:
        steps = [int(s) for s in args.sizes.split(",")] if args.sweep else [args.uavs]

        def run(x: int) -> dict[str, Any]:
            return run_full(x, args.hosts, args.seconds, args.per_mission, args.batch_size, args.bus_auth, args.spread)

    rows = []
    failures = 0
    for x in steps[:10]:
        before = calibration()
        try:
            row = run(x)
        except Exception as e:
            row = {"mode": args.mode, "step": x, "error": f"{type(e).__name__}: {e}"[-8000:]}
        row["date"] = datetime.now(UTC).isoformat(timespec="seconds")
        row["calibration"] = {"before": before, "after": calibration()}  # the machine's speed around the run
        row["meets_target"] = "error" not in row and meets(row)
        log(json.dumps(row))
        rows.append(row)
        if not row["meets_target"]:
            failures += 1
            if failures >= args.stop_after_failures:
                break
    key = "rate_target_per_s" if args.mode == "server" else "uavs"
    best = max((r[key] for r in rows if r["meets_target"]), default=None)
    out: dict[str, Any] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    if args.sweep:
        out.update(mode=args.mode, rows=rows, ceiling_meeting_target=best)
    else:
        out.update(rows[0])
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
