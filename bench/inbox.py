"""Micro-benchmark of handing received states to the fleet registry (server.fleet): prints one JSON object.

    .venv/bin/python bench/inbox.py [--uavs 2000] [--batch 200] [--rounds 10] [--repeats 7]

A :class:`server.fleet.inbox.BusInbox` on an in-memory bus and a :class:`server.fleet.registry.FleetRegistry`,
as the station has them: each round ``--uavs`` UavStates arrive in batches of ``--batch``
(:meth:`BusInbox.on_states`, the bus's batch callback), then one drain applies them
(:meth:`BusInbox.drain_into`). Figure: process CPU µs per state, median and worst of ``--repeats``
timed groups of ``--rounds`` rounds (the first group warms up). Single-threaded; keep other load off.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from datetime import UTC, datetime
from typing import Any

from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)
from hub import rounds_of  # bench/hub.py: the same rounds of states

from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry


def measure(uavs: int, batch: int, rounds: int, repeats: int) -> dict[str, Any]:
    """CPU µs per state through the inbox into the registry (module docstring)."""
    clock = ManualClock()
    inbox = BusInbox(InMemoryBus(), clock=clock)
    registry = FleetRegistry(clock=clock)
    data = rounds_of(uavs, rounds)
    per_state_us: list[float] = []
    for group in range(repeats + 1):  # the first group warms up
        t0 = time.process_time()
        for states in data:
            clock.advance(0.1)
            for j in range(0, uavs, batch):
                inbox.on_states(states[j : j + batch])
            inbox.drain_into(registry)
        if group:
            per_state_us.append((time.process_time() - t0) / (rounds * uavs) * 1e6)
    if len(registry) != uavs:
        raise RuntimeError(f"the registry holds {len(registry)} UAVs, expected {uavs}")
    return {"median": round(statistics.median(per_state_us), 3), "worst": round(max(per_state_us), 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=2000, help="UAVs (10-20000)")
    ap.add_argument("--batch", type=int, default=200, help="states per on_states call (1-20000)")
    ap.add_argument("--rounds", type=int, default=10, help="rounds per timed group (1-1000)")
    ap.add_argument("--repeats", type=int, default=7, help="timed groups (3-50)")
    args = ap.parse_args(argv)
    for name, value, lo, hi in (
        ("--uavs", args.uavs, 10, 20000),
        ("--batch", args.batch, 1, 20000),
        ("--rounds", args.rounds, 1, 1000),
        ("--repeats", args.repeats, 3, 50),
    ):
        if not lo <= value <= hi:
            ap.error(f"{name} must be in [{lo}, {hi}], got {value}")
    before = calibration()
    out = {
        "bench": "inbox",
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "uavs": args.uavs,
        "batch": args.batch,
        "cpu_us_per_state": measure(args.uavs, args.batch, args.rounds, args.repeats),
        "calibration": {"before": before, "after": calibration()},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
