"""Benchmark: how many vehicles one agent-host process flies in real time. Prints JSON.

For each fleet size N: a router in this process, one `skyring agent --count N` host process,
every vehicle assigned a ring mission (two neighbours each, all in the same host, but each
with its own subscriptions), time_scale 1, 20 Hz control, 10 Hz publish. Over a measurement
window it reads the host's counters (ticks, missed ticks: ticks that could not run within
their own 50 ms period) and its CPU time from /proc, plus the publish -> neighbour-receive
latency. Not a test: numbers on this 2-core machine are noisy.

``--missions K`` splits the N vehicles into K rings of consecutive ids whose clocks start 50/K ms
apart, as missions started one after another are (the whole system's shape: a host's ticks then
come in K phases a period); ``loop_passes_per_s`` is how often the host's loop ran.

    python bench/agents.py [--sizes 100,500,1000] [--window 10] [--missions 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

import zenoh
from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)

from protocol import Command, CommandReply, Keys
from protocol.command_client import AttemptFailed, CommandPolicy, deliver_all, zenoh_attempt
from protocol.mission import MissionSpec
from protocol.zenoh_config import build_config, free_loopback_port, open_router
from uav_agent.swarm import Observer, plan_assignments, send_command

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / CLK_TCK


def stats(session: zenoh.Session, keys: Keys, host: str) -> dict[str, Any]:
    for _ in range(20):
        for r in session.get(f"{keys.prefix}/agent/{host}/stats", timeout=5.0):
            if r.ok is not None:
                return dict(json.loads(r.ok.payload.to_bytes()))
        time.sleep(0.2)
    raise RuntimeError("no stats")


def ring_spec(n: int, first: int = 0) -> MissionSpec:
    """UAVs ``first`` .. ``first + n - 1`` where `skyring agent --count` puts them (x = 1000, y = 150 i),
    ring in CCW order."""
    return MissionSpec.model_validate(
        {
            "architecture": "ring",
            "uavs": [{"id": f"b-{i + 1}", "position_m": [1000.0, 150.0 * i]} for i in range(first, first + n)],
        }
    )


def mission_slices(n: int, missions: int) -> list[tuple[int, int]]:
    """(first, count) of each of ``missions`` rings over ``n`` vehicles, sizes differing by at most one."""
    if not 1 <= missions <= max(1, n // 2):
        raise ValueError(
            f"--missions must be in [1, {max(1, n // 2)}] for {n} vehicles (a ring needs 2), got {missions}"
        )
    base, extra = divmod(n, missions)
    out, first = [], 0
    for k in range(missions):
        count = base + (1 if k < extra else 0)
        out.append((first, count))
        first += count
    return out


def measure(n: int, window_s: float, max_parallel: int | None, missions: int = 1) -> dict[str, Any]:
    port = free_loopback_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys("bench")
    host = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skyring.cli",
            "agent",
            "--count",
            str(n),
            "--id-prefix",
            "b",
            "--host-id",
            "bench-host",
            "--prefix",
            keys.prefix,
            "--connect",
            endpoint,
            "--insecure-bus",  # the bench's router (open_router) authenticates no one
        ],
        stdout=subprocess.DEVNULL,
        stderr=open(f"/tmp/skyring-bench-agent-{n}.log", "wb"),  # noqa: SIM115
    )
    session = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    obs = Observer(session, keys)
    try:
        t_start = time.monotonic()
        ids = [f"b-{i + 1}" for i in range(n)]
        while not obs.wait_alive(ids, 1.0):
            if host.poll() is not None:  # a host that failed to start is a failed run, at once
                with open(f"/tmp/skyring-bench-agent-{n}.log", "rb") as f:
                    tail = f.read()[-2000:].decode(errors="replace")
                raise RuntimeError(f"the agent host exited with status {host.returncode}: {tail}")
            if time.monotonic() - t_start > 300.0:
                raise RuntimeError(f"{n} vehicles not alive after 300 s")
        declared_s = time.monotonic() - t_start
        obs.close()  # the bench itself should not load the router with every state
        t0 = time.monotonic()
        epoch_ns = time.time_ns()
        cmds = [
            cmd
            for k, (first, count) in enumerate(mission_slices(n, missions))
            for cmd in plan_assignments(
                ring_spec(count, first),
                mission_id="bench" if missions == 1 else f"bench-{k}",
                t0_ns=epoch_ns + k * 50_000_000 // missions,  # each mission's ticks in a phase of its own
                time_scale=1.0,
                target_id="t",
            )
        ]
        starts = {
            uid: Command(op="start", command_id=f"start-{uid}", stamp_ns=time.time_ns(), t_s=0.0) for uid, _ in cmds
        }
        if max_parallel is None:  # one command at a time, waiting for each reply
            for uid, c in cmds:
                for cmd in (c, starts[uid]):
                    r = send_command(session, keys, uid, cmd, timeout_s=10.0)
                    if not (isinstance(r, CommandReply) and r.ok):
                        raise RuntimeError(f"{cmd.op} {uid}: {r}")
        else:  # as the station's manager does: every assign, then every start, max_parallel at a time
            policy = CommandPolicy(max_parallel=max_parallel)

            def attempt(uid: str, cmd: Command, timeout_s: float) -> CommandReply | AttemptFailed:
                return zenoh_attempt(session, keys, uid, cmd, timeout_s)

            for batch in (dict(cmds), starts):
                failed = {u: r for u, r in deliver_all(attempt, batch, policy).items() if not r.ok}
                if failed:
                    raise RuntimeError(f"{len(failed)} of {len(batch)} failed, e.g. {next(iter(failed.values()))}")
        assign_s = time.monotonic() - t0
        time.sleep(3.0)  # warm-up: neighbours' first samples, gap initialisation
        a, cpu_a, ta = stats(session, keys, "bench-host"), cpu_s(host.pid), time.monotonic()
        time.sleep(window_s)
        b, cpu_b, tb = stats(session, keys, "bench-host"), cpu_s(host.pid), time.monotonic()
        ticks = b["ticks"] - a["ticks"]
        missed = b["missed_ticks"] - a["missed_ticks"]
        tracking = sum(1 for v in b["vehicles"].values() if v["mode"] == "tracking")
        degraded = sum(1 for v in b["vehicles"].values() if v["degraded"])
        return {
            "vehicles": n,
            "missions": missions,
            "tracking": tracking,
            "degraded": degraded,
            "declare_s": round(declared_s, 2),
            "assign_s": round(assign_s, 2),
            "assign_max_parallel": max_parallel,
            "window_s": round(tb - ta, 2),
            "ticks_per_s": round(ticks / (tb - ta)),
            "expected_ticks_per_s": 20 * n,
            "missed_ticks": missed,
            "published_per_s": round((b["published"] - a["published"]) / (tb - ta)),
            "loop_passes_per_s": round((b["loop_iterations"] - a["loop_iterations"]) / (tb - ta), 1),
            "cpu_share_of_one_core": round((cpu_b - cpu_a) / (tb - ta), 3),
            "latency_ms": b["latency_ms"],
            "sustained": missed == 0 and ticks >= 0.98 * 20 * n * (tb - ta),
        }
    finally:
        host.terminate()
        try:
            host.wait(timeout=30)
        except subprocess.TimeoutExpired:
            host.kill()
        session.close()
        router.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="100,500,1000,1500", help="comma-separated fleet sizes")
    ap.add_argument("--window", type=float, default=10.0, help="measurement window, s")
    ap.add_argument(
        "--max-parallel", type=int, default=CommandPolicy().max_parallel,
        help="commands in flight at once while assigning, as the station sends them (0: one at a time)",
    )  # fmt: skip
    ap.add_argument("--missions", type=int, default=1, help="rings per host, clocks 50/K ms apart (module docstring)")
    args = ap.parse_args()
    if args.max_parallel < 0:
        ap.error(f"--max-parallel must be >= 0, got {args.max_parallel}")
    sizes = [int(s) for s in args.sizes.split(",")]
    for n in sizes:
        try:
            mission_slices(n, args.missions)
        except ValueError as e:
            ap.error(str(e))
    before = calibration()
    rows = [measure(n, args.window, args.max_parallel or None, args.missions) for n in sizes]
    after = calibration()
    best = max((r["vehicles"] for r in rows if r["sustained"]), default=0)
    at100 = next((r for r in rows if r["vehicles"] == 100), None)
    print(
        json.dumps(
            {
                "machine": {"cpus": os.cpu_count()},
                "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "calibration": {"before": before, "after": after},  # the machine's speed around the runs
                "rows": rows,
                "max_sustained_vehicles_measured": best,
                "latency_at_100_ms": at100["latency_ms"] if at100 else None,
                "targets": {
                    "ge_1000_vehicles_per_host": best >= 1000,
                    "assign_1000_le_3_s": next((r["assign_s"] <= 3.0 for r in rows if r["vehicles"] == 1000), None),
                },
                "note": "missed ticks: controller ticks that could not run within their own period",
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
