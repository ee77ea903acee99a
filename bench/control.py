"""Benchmark of the control plane (issue 16 target 2): manager ticks while hosts are slow, mission starts.

Prints one JSON object on stdout. Against a real ``skyring serve`` (embedded Zenoh router, SQLite in
a temporary directory) and ``--hosts`` stub agent hosts (this file with ``--role host``, real Zenoh
peers): each declares a liveliness token and a command queryable per UAV, publishes a valid UavState
per UAV at ``--hz`` (idle where the mission spec places it; once a UAV acked ``start``, ``tracking``
that mission in its slot), and acks every command after a delay it is told on its stdin (0 at
first). Stubs, not ``skyring agent``: the control laws of 2000 vehicles would take this machine's
two cores and measure the hosts, not the station's control plane.

1. **prompt**: every host answers at once; ``--uavs`` UAVs in missions of ``--per-mission`` (ring,
   bench/pipeline.py's ``fleet_specs``; mission k on host k mod H) are created and started one
   after the other through the REST API, each ``POST /missions/{id}/start`` -> 200 timed.
2. **overloaded**: host 1 answers every command after ``--slow-delay-s`` (an overloaded host);
   ``--cycle`` missions (half of them on host 1) are aborted and started again as new missions on
   the same UAVs through the API, one client thread per mission, while the fleet of ``--uavs``
   keeps publishing. The phase lasts until those calls are answered and at least ``--seconds``.

Per phase: the manager's tick durations from ``/metrics`` (``skyring_manager_tick_recent_seconds``:
quantiles of the last 600 ticks, read at the phase's end, so ``--seconds`` >= 60 makes them the
phase's), ticks per second (``skyring_manager_ticks_total`` over the phase: 10 when no tick
waits), the longest time without a tick (``/metrics`` read every 0.25 s), the lifetime ``tick_max``
before and after, the most operations in flight seen, every API call's duration, and the machine's
calibration (bench/calibrate.py) and load average.
``--station-root DIR`` runs the station (and the stubs) from another checkout, e.g. the main
branch, for A/B runs (a station without the tick quantiles reports only ticks/s and tick_max).

    python bench/control.py --uavs 2000 --hosts 2 --seconds 60
    python bench/control.py --station-root /work/main --uavs 2000 --seconds 60

Not a test: numbers move with other load on the machine. Results, dated: docs/capacity.md.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pipeline  # bench/pipeline.py (this script's directory is on sys.path)
from calibrate import calibration
from pipeline import PREFIX, Procs, Server, fleet_specs, log

HERE = Path(__file__).resolve().parent


# --- the stub host (a child process: --role host) -------------------------------------------


def _state_parts(uav_id: str, xy: list[float], mission_id: str | None, slot: int | None) -> tuple[bytes, ...]:
    """An encoded UavState of ``uav_id`` at ``xy`` (m), cut around ``seq`` and ``stamp_ns``."""
    from protocol import UavState, encode

    x_m, y_m = xy
    seq, stamp = 987654321, 1234567890123456789
    tracking = mission_id is not None
    state = UavState(
        uav_id=uav_id, seq=seq, t_s=0.0, stamp_ns=stamp, x_m=x_m, y_m=y_m, z_m=120.0, heading_rad=1.5,
        airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=0.0, vy_mps=20.0, mode="tracking" if tracking else "idle",
        mission_id=mission_id, slot=slot, range_m=2300.0 if tracking else None, bearing_rad=None,
    )  # fmt: skip
    data = encode(state)
    a, rest = data.split(b'"seq":%d' % seq)
    b, c = rest.split(b'"stamp_ns":%d' % stamp)
    return a + b'"seq":', b + b'"stamp_ns":', c


def run_host(args: argparse.Namespace) -> int:
    import zenoh

    from protocol import ENCODING, Command, CommandReply, Keys, decode, encode
    from protocol.zenoh_config import build_config
    from server.bus.memory_bus import ACK_MODE

    keys = Keys(PREFIX)
    where: dict[str, list[float]] = json.loads(Path(args.uavs_file).read_text())
    ids = list(where)
    parts = {u: _state_parts(u, where[u], None, None) for u in ids}
    assigned: dict[str, tuple[str, int]] = {}
    lock = threading.Lock()
    delay = [0.0]
    due: list[tuple[float, int, str, Any, Command]] = []
    wake = threading.Condition(lock)
    answered = [0]
    stopping = threading.Event()
    session = zenoh.open(build_config(mode="peer", connect=[args.connect]))

    def on_query(uav_id: str, query: Any) -> None:
        payload = query.payload
        try:
            cmd = decode(payload.to_bytes() if payload is not None else b"", Command)
        except Exception:
            return
        with wake:
            heapq.heappush(due, (time.monotonic() + delay[0], answered[0] + len(due), uav_id, query, cmd))
            wake.notify()

    def replier() -> None:
        while not stopping.is_set():
            with wake:
                while not due or due[0][0] > time.monotonic():
                    if stopping.is_set():
                        return
                    wake.wait(timeout=max(0.001, due[0][0] - time.monotonic()) if due else 0.5)
                _, _, uav_id, query, cmd = heapq.heappop(due)
            if cmd.op == "assign" and cmd.mission_id is not None and cmd.slot is not None:
                assigned[uav_id] = (cmd.mission_id, cmd.slot)
            elif cmd.op == "start" and uav_id in assigned:
                parts[uav_id] = _state_parts(uav_id, where[uav_id], *assigned[uav_id])
            elif cmd.op in ("abort", "release", "return"):
                parts[uav_id] = _state_parts(uav_id, where[uav_id], None, None)
            reply = CommandReply(
                command_id=cmd.command_id, uav_id=uav_id, ok=True, reason="", stamp_ns=time.time_ns(), t_s=0.0,
                mode=ACK_MODE.get(cmd.op, "idle"),
            )  # fmt: skip
            with contextlib.suppress(zenoh.ZError):
                query.reply(query.key_expr, encode(reply), encoding=ENCODING)
            del query
            answered[0] += 1

    block = zenoh.CongestionControl.BLOCK
    pubs = {u: session.declare_publisher(keys.uav_state(u), encoding=ENCODING, congestion_control=block) for u in ids}

    def handler(uav_id: str) -> Callable[[Any], None]:
        return lambda query: on_query(uav_id, query)

    queryables = [session.declare_queryable(keys.uav_cmd(u), handler(u)) for u in ids]
    tokens = [session.liveliness().declare_token(keys.alive_uav(u)) for u in ids]
    threading.Thread(target=replier, name="stub-replier", daemon=True).start()

    def control() -> None:  # stdin: "delay S" | "stop"
        for line in sys.stdin:
            word, _, value = line.strip().partition(" ")
            if word == "delay":
                with wake:
                    delay[0] = float(value)
            elif word == "stop":
                break
        stopping.set()

    threading.Thread(target=control, name="stub-control", daemon=True).start()
    print(json.dumps({"ready": len(ids)}), flush=True)
    rate = len(ids) * args.hz
    sent = 0
    t0 = time.monotonic()
    while not stopping.is_set():
        due_n = int((time.monotonic() - t0) * rate) + 1
        if due_n <= sent:
            time.sleep(min(0.005, (sent - due_n + 1) / rate))
            continue
        for j in range(sent, due_n):
            seq, i = divmod(j, len(ids))
            u = ids[i]
            a, b, c = parts[u]
            pubs[u].put(b"".join((a, str(seq).encode(), b, str(time.time_ns()).encode(), c)))
        sent = due_n
    for q in queryables:
        q.undeclare()  # type: ignore[no-untyped-call]
    for tok in tokens:
        tok.undeclare()  # type: ignore[no-untyped-call]
    session.close()  # type: ignore[no-untyped-call]
    print(json.dumps({"published": sent, "answered": answered[0]}), flush=True)
    return 0


# --- the bench -----------------------------------------------------------------------------------


class Sampler:
    """Reads ``/metrics`` every 0.25 s (it does not wait for the manager thread): the most operations
    in flight seen, and the longest time the tick counter stood still (a tick, or a job, that kept
    the next tick waiting)."""

    def __init__(self, server: Server) -> None:
        self.server = server
        self.max_in_flight = 0.0
        self.longest_still_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        ticks, since = -1.0, time.monotonic()
        while not self._stop.wait(0.25):
            with contextlib.suppress(Exception):
                m = self.server.metrics()
                now = time.monotonic()
                self.max_in_flight = max(self.max_in_flight, m.get("operations_in_flight", 0.0))
                if m.get("manager_ticks_total", 0.0) != ticks:
                    ticks, since = m.get("manager_ticks_total", 0.0), now
                self.longest_still_s = max(self.longest_still_s, now - since)

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join(5)
        return {
            "max_operations_in_flight": self.max_in_flight,
            "longest_without_tick_s": round(self.longest_still_s, 2),
        }


def _ticks(m: dict[str, float]) -> dict[str, Any]:
    q = {k: m.get(f'manager_tick_recent_seconds{{quantile="{k}"}}') for k in ("0.5", "0.99", "1")}
    return {
        "p50_ms": None if q["0.5"] is None else round(q["0.5"] * 1e3, 1),
        "p99_ms": None if q["0.99"] is None else round(q["0.99"] * 1e3, 1),
        "max_ms": None if q["1"] is None else round(q["1"] * 1e3, 1),
        "lifetime_max_ms": round(m.get("manager_tick_max_seconds", float("nan")) * 1e3, 1),
    }


def _phase(server: Server, began: dict[str, float], t0: float, calls: list[dict[str, Any]]) -> dict[str, Any]:
    m = server.metrics()
    dt = time.monotonic() - t0
    durations = sorted(c["s"] for c in calls)
    return {
        "seconds": round(dt, 1),
        "ticks_per_s": round((m.get("manager_ticks_total", 0.0) - began.get("manager_ticks_total", 0.0)) / dt, 2),
        "tick": _ticks(m),
        "lifetime_tick_max_ms_before": round(began.get("manager_tick_max_seconds", float("nan")) * 1e3, 1),
        "api_calls": len(calls),
        "api_s_median": round(durations[len(durations) // 2], 3) if durations else None,
        "api_s_max": round(durations[-1], 3) if durations else None,
        "api_errors": [c["error"] for c in calls if c.get("error")][:5],
        "loadavg": os.getloadavg(),
    }


def _timed(server: Server, what: str, method: str, path: str, body: Any = None) -> dict[str, Any]:
    t = time.monotonic()
    out: dict[str, Any] = {"what": what}
    try:
        out["body"] = server.api(method, path, body)
    except Exception as e:
        out["error"] = f"{what}: {e}"[:300]
    out["s"] = time.monotonic() - t
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    specs = fleet_specs(args.uavs, args.per_mission)
    with tempfile.TemporaryDirectory(prefix="skyring-control-") as tmp:
        procs = Procs(Path(tmp))
        try:
            server = Server(procs)
            hosts = [f"stub-{h + 1}" for h in range(args.hosts)]
            for h, host in enumerate(hosts):
                mine = {u["id"]: u["position_m"] for k, s in enumerate(specs) if k % args.hosts == h for u in s["uavs"]}
                path = Path(tmp) / f"{host}.json"
                path.write_text(json.dumps(mine))
                procs.spawn(
                    host,
                    [sys.executable, str(HERE / "control.py"), "--role", "host", "--uavs-file", str(path),
                     "--connect", server.router, "--hz", str(args.hz)],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                )  # fmt: skip
            for host in hosts:
                line = procs.procs[host].stdout.readline()  # type: ignore[union-attr]
                if b"ready" not in line:
                    raise RuntimeError(f"{host} did not start: {procs.log_tail(host)}")
            server.wait_uavs(args.uavs, 120, link="active")
            log(f"{args.uavs} UAVs active")
            # -- 1. prompt: start every mission, one after the other
            began, t0 = server.metrics(), time.monotonic()
            sampler = Sampler(server)
            starts = []
            missions = []
            for s in specs:
                mid = server.api("POST", "/api/v1/missions", s)["id"]
                starts.append(_timed(server, f"start {mid}", "POST", f"/api/v1/missions/{mid}/start", {}))
                missions.append(mid)
                log(f"started {mid} in {starts[-1]['s']:.2f} s")
            time.sleep(max(0.0, args.seconds - (time.monotonic() - t0)))
            prompt = {**_phase(server, began, t0, starts), **sampler.stop()}
            # -- 2. overloaded: host 1 answers after a delay; missions aborted and started again
            slow = procs.procs[hosts[0]].stdin
            assert slow is not None
            slow.write(f"delay {args.slow_delay_s}\n".encode())
            slow.flush()
            began, t0 = server.metrics(), time.monotonic()
            sampler = Sampler(server)

            def cycle(k: int) -> list[dict[str, Any]]:
                spec = dict(specs[k], name=f"{specs[k]['name']}-again")
                out = [_timed(server, f"abort {missions[k]}", "POST", f"/api/v1/missions/{missions[k]}/abort", {})]
                mid = server.api("POST", "/api/v1/missions", spec)["id"]
                out.append(_timed(server, f"start {mid}", "POST", f"/api/v1/missions/{mid}/start", {}))
                return out

            with ThreadPoolExecutor(max_workers=max(1, args.cycle)) as pool:
                calls = [c for cs in pool.map(cycle, range(min(args.cycle, len(specs)))) for c in cs]
            time.sleep(max(0.0, args.seconds - (time.monotonic() - t0)))
            overloaded = {**_phase(server, began, t0, calls), **sampler.stop()}
            overloaded["slow_host_uavs"] = sum(len(s["uavs"]) for k, s in enumerate(specs) if k % args.hosts == 0)
            overloaded["calls"] = {c["what"]: round(c["s"], 2) for c in calls}
            return {
                "uavs": args.uavs,
                "hosts": args.hosts,
                "hz": args.hz,
                "per_mission": args.per_mission,
                "slow_delay_s": args.slow_delay_s,
                "cycled_missions": min(args.cycle, len(specs)),
                "station_root": str(pipeline.ROOT),
                "prompt": {**prompt, "start_s": [round(c["s"], 3) for c in starts]},
                "overloaded": overloaded,
            }
        finally:
            for host in procs.procs:
                stdin = procs.procs[host].stdin
                if stdin is not None:
                    with contextlib.suppress(OSError):
                        stdin.write(b"stop\n")
                        stdin.flush()
            procs.stop_all()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", type=int, default=2000)
    ap.add_argument("--hosts", type=int, default=2)
    ap.add_argument("--per-mission", type=int, default=200)
    ap.add_argument("--hz", type=float, default=10.0, help="states per UAV per second")
    ap.add_argument("--slow-delay-s", type=float, default=1.0, help="overloaded: host 1's reply delay")
    ap.add_argument("--cycle", type=int, default=2, help="overloaded: missions aborted and started again")
    ap.add_argument("--seconds", type=float, default=60.0, help="each phase lasts at least this (at most 600)")
    ap.add_argument("--station-root", type=Path, help="run the station from this checkout (A/B)")
    ap.add_argument("--role", choices=("bench", "host"), default="bench", help=argparse.SUPPRESS)
    ap.add_argument("--uavs-file", help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == "host":
        return run_host(args)
    if not 0 < args.seconds <= 600:
        ap.error("--seconds must be in (0, 600]")
    if args.station_root is not None:
        pipeline.ROOT = args.station_root.resolve()  # the children's PYTHONPATH (pipeline.child_env)
    os.chdir(pipeline.ROOT)  # and their working directory: ``python -m skyring.cli`` imports from it first
    before = calibration()
    try:
        row = run(args)
    except Exception as e:
        row = {"error": f"{type(e).__name__}: {e}"[-4000:]}
    row["date"] = datetime.now(UTC).isoformat(timespec="seconds")
    row["calibration"] = {"before": before, "after": calibration()}
    row["cpus"] = os.cpu_count()
    print(json.dumps(row, indent=2))
    return 0 if "error" not in row else 1


if __name__ == "__main__":
    raise SystemExit(main())
