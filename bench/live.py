"""Benchmark of the live mission monitor (server.live.monitor): one update's time vs fleet size. Prints one JSON object.

For n = 4, 100, 1000, 2000 (``--sizes``) and two layouts, the median and p90 wall time of
:meth:`MissionMonitor.update` over ``--updates`` calls (new states every call, as at 10 Hz):

- ``orbit``: n UAVs of a ring on their standoff circle (radius max(300 m, n * 80 m / 2 pi), so
  neighbours are about 80 m apart) with 1 m radius noise, one altitude (no separation alerts):
  the nominal case;
- ``crowded``: n UAVs starting uniformly in a 2 km x 2 km square at 100–200 m altitude, each
  flying straight at 20 m/s on its own random heading (wrapping around the square): many close
  pairs, separation alerts raised and cleared as they cross.

Times include building the metrics dict (not JSON encoding). Not a test: on this 2-core machine
numbers move by ±30 % with other load; the budget at 10 Hz is 100 ms per update.

    python bench/live.py [--sizes 4 100 1000 2000] [--updates 50]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time
from typing import Any

import numpy as np

from protocol.messages import UavState
from protocol.mission import MissionSpec
from server.fleet.registry import LinkState
from server.live.monitor import MissionMonitor
from sim_core.formation import plan_formation

MID = "m-bench"


def _state(uid: str, slot: int, t_s: float, x: float, y: float, z: float) -> UavState:
    r = math.hypot(x, y)
    return UavState(
        uav_id=uid,
        seq=int(t_s * 10),
        t_s=t_s,
        stamp_ns=1_765_000_000_000_000_000 + int(t_s * 1e9),
        x_m=x,
        y_m=y,
        z_m=z,
        heading_rad=0.0,
        airspeed_mps=20.0,
        turn_rate_radps=0.05,
        vx_mps=0.0,
        vy_mps=20.0,
        mode="tracking",
        mission_id=MID,
        slot=slot,
        range_m=r,
        bearing_rad=math.atan2(y, x),
    )


def run(n: int, layout: str, updates: int) -> dict[str, Any]:
    rd = max(300.0, n * 80.0 / (2 * math.pi))
    ids = [f"uav-{k}" for k in range(n)]
    bearings = [2 * math.pi * k / n for k in range(n)]
    spec = MissionSpec.model_validate(
        {
            "architecture": "ring",
            "standoff_radius_m": rd,
            "ordering": "as_listed",
            "uavs": [
                {"id": u, "position_m": [2 * rd * math.cos(b), 2 * rd * math.sin(b)]}
                for u, b in zip(ids, bearings, strict=True)
            ],
        }
    )
    mon = MissionMonitor(spec, ids, plan_formation("ring", ids, bearings), mission_id=MID)
    links: dict[str, LinkState] = dict.fromkeys(ids, "active")
    rng = np.random.default_rng(n)
    times, events, alerts = [], 0, 0
    cx, cy, cz = rng.uniform(-1000, 1000, n), rng.uniform(-1000, 1000, n), rng.uniform(100, 200, n)
    heading = rng.uniform(0, 2 * math.pi, n)
    for k in range(updates):
        t = 0.1 * k
        if layout == "orbit":
            b = np.asarray(bearings) + 20.0 * t / rd
            r = rd + rng.normal(0, 1.0, n)
            x, y, z = r * np.cos(b), r * np.sin(b), np.full(n, 120.0)
        else:
            x = (cx + 20.0 * t * np.cos(heading) + 1000.0) % 2000.0 - 1000.0
            y = (cy + 20.0 * t * np.sin(heading) + 1000.0) % 2000.0 - 1000.0
            z = cz
        states = {
            u: _state(u, s, t, float(xs), float(ys), float(zs))
            for s, (u, xs, ys, zs) in enumerate(zip(ids, x, y, z, strict=True))
        }
        t0 = time.perf_counter()
        upd = mon.update(states, links, t)
        times.append(time.perf_counter() - t0)
        events += len(upd.events)
        alerts = len(upd.metrics["alerts"])
    times.sort()
    return {
        "n": n,
        "layout": layout,
        "update_ms_median": round(statistics.median(times) * 1e3, 3),
        "update_ms_p90": round(times[int(0.9 * (len(times) - 1))] * 1e3, 3),
        "events_per_update": round(events / updates, 1),
        "alerts_active_last": alerts,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 100, 1000, 2000])
    ap.add_argument("--updates", type=int, default=50)
    args = ap.parse_args()
    results = [run(n, layout, args.updates) for layout in ("orbit", "crowded") for n in args.sizes]
    print(
        json.dumps(
            {
                "benchmark": "server.live.monitor.MissionMonitor.update",
                "python": platform.python_version(),
                "results": results,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
