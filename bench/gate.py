"""Cost of the plausibility gate (issue 15, docs/plausibility.md) per state, next to the decode it
follows, timed in the same run. Prints one JSON object.

The station and its storage worker pass every received ``UavState`` through
:class:`server.ingest.states.StateGate` (``admit``) after decoding it. This times both on the same
stream: ``--uavs`` UAVs flying a 300 m circle at 20 m/s, 10 Hz, in relay-sized batches of one
sample of every UAV, encoded once beforehand. Rounds alternate decode, the gate and the gate on its
Python path (as where ``protocol/_judge.c`` was not built; a gate of its own on the same states)
(``--rounds``, each ``--batches`` batches), so a change of the machine's speed hits all alike; it
reports the median and worst round of each, in microseconds per state, the gate's cost as a share of the decode, and
the share of the whole station's per-state CPU (``--station-us-per-state``: the station plus
storage worker measured with bench/pipeline.py; 85 us at 10 k/s in issue 16's measurement) that
the gate adds, against issue 15's budget of 5 %. Every state is plausible (none quarantined): the
usual case, and the one the budget is about.

    python bench/gate.py [--uavs 1000] [--rounds 7] [--batches 20]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from datetime import UTC, datetime

from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)

from protocol import UavState, decode, encode, plausible
from server.ingest.states import StateGate

T0_NS = 1_797_000_000_000_000_000
RADIUS_M = 300.0
SPEED_MPS = 20.0


def batch(uavs: int, k: int) -> list[bytes]:
    """Sample ``k`` (t = 0.1 k s) of every UAV, encoded, UAV ``i`` at phase 2 pi i / uavs on the circle."""
    t_s = 0.1 * k
    out = []
    for i in range(uavs):
        a = 2 * math.pi * i / uavs + SPEED_MPS / RADIUS_M * t_s
        st = UavState(uav_id=f"u{i}", seq=k, t_s=t_s, stamp_ns=T0_NS + int(t_s * 1e9),
                      x_m=RADIUS_M * math.cos(a), y_m=RADIUS_M * math.sin(a), z_m=100.0,
                      heading_rad=a + math.pi / 2, airspeed_mps=SPEED_MPS, turn_rate_radps=SPEED_MPS / RADIUS_M,
                      vx_mps=-SPEED_MPS * math.sin(a), vy_mps=SPEED_MPS * math.cos(a), mode="tracking")  # fmt: skip
        out.append(encode(st))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", type=int, default=1000, help="UAVs per batch (1-20000)")
    ap.add_argument("--rounds", type=int, default=7, help="timed rounds of each (3-50)")
    ap.add_argument("--batches", type=int, default=20, help="batches per round (1-1000)")
    ap.add_argument("--station-us-per-state", type=float, default=85.0, help="station CPU per state (us)")
    args = ap.parse_args(argv)
    if not (1 <= args.uavs <= 20_000 and 3 <= args.rounds <= 50 and 1 <= args.batches <= 1000):
        ap.error("--uavs in [1, 20000], --rounds in [3, 50], --batches in [1, 1000]")
    if not (math.isfinite(args.station_us_per_state) and args.station_us_per_state > 0):
        ap.error("--station-us-per-state must be finite and > 0")
    before = calibration()
    total = args.rounds * args.batches
    payloads = [batch(args.uavs, k) for k in range(total + 1)]
    decoded = [[decode(p, UavState) for p in b] for b in payloads]
    # the gate's clock: receipt times 0.1 s apart, as the stream's own
    clock_s = [0.0]
    gate = StateGate(clock=lambda: clock_s[0])
    gate_py = StateGate(clock=lambda: clock_s[0])  # the same judge on its Python path (no extension)
    compiled = plausible._usual
    gate.admit(decoded[0])  # every UAV's first state: its baseline
    gate_py.admit(decoded[0])
    decode_us: list[float] = []
    gate_us: list[float] = []
    python_us: list[float] = []
    admitted = 0
    n = args.uavs * args.batches
    for r in range(args.rounds):
        ks = range(1 + r * args.batches, 1 + (r + 1) * args.batches)
        t = time.perf_counter()
        for k in ks:
            for p in payloads[k]:
                decode(p, UavState)
        decode_us.append((time.perf_counter() - t) / n * 1e6)
        t = time.perf_counter()
        for k in ks:
            clock_s[0] = 0.1 * k
            admitted += len(gate.admit(decoded[k]))
        gate_us.append((time.perf_counter() - t) / n * 1e6)
        plausible._usual = None
        try:
            t = time.perf_counter()
            for k in ks:
                clock_s[0] = 0.1 * k
                admitted += len(gate_py.admit(decoded[k]))
            python_us.append((time.perf_counter() - t) / n * 1e6)
        finally:
            plausible._usual = compiled
    if admitted != 2 * total * args.uavs:
        lost = 2 * total * args.uavs - admitted
        raise RuntimeError(f"the gates quarantined {lost} plausible states: {gate.counts()}, {gate_py.counts()}")
    med_gate, worst_gate = statistics.median(gate_us), max(gate_us)
    out = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "uavs": args.uavs,
        "states_timed": total * args.uavs,
        "decode_us_per_state": {"median": round(statistics.median(decode_us), 3), "worst": round(max(decode_us), 3)},
        "judge_compiled": plausible.JUDGE_COMPILED,
        "gate_us_per_state": {"median": round(med_gate, 3), "worst": round(worst_gate, 3)},
        "gate_python_path_us_per_state": {
            "median": round(statistics.median(python_us), 3),
            "worst": round(max(python_us), 3),
        },
        "gate_over_decode": {
            "median": round(statistics.median(g / d for g, d in zip(gate_us, decode_us, strict=True)), 3),
            "worst": round(max(g / d for g, d in zip(gate_us, decode_us, strict=True)), 3),
        },
        "station_us_per_state": args.station_us_per_state,
        "gate_share_of_station": {
            "median": round(med_gate / args.station_us_per_state, 4),
            "worst": round(worst_gate / args.station_us_per_state, 4),
        },
        "budget_share": 0.05,
        "calibration": {"before": before, "after": calibration()},
    }
    out["meets_budget"] = {k: v <= 0.05 for k, v in out["gate_share_of_station"].items()}  # type: ignore[attr-defined]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
