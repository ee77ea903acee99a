"""The station against the minimal pipeline (issue 16 target 1), in one run. Prints one JSON object.

``../shared/perf-baseline/run.sh NxHZ`` is the floor: a Zenoh router and one uvicorn process that
decodes each state once, batches it into SQLite and sends the raw JSON on to 10 WebSocket clients,
fed by one publisher that puts every UAV's state once per 100 ms period, back to back (it runs each
level twice, 8 s each). Against it, ``bench/pipeline.py``'s server mode at the same rate with the
same offered shape (``--shape burst``) and as many WebSocket clients (``--ws-clients``, 10: the
bench's measuring client and ``--ws-clients - 1`` that only count frames, as the baseline's do):
``skyring serve`` (its router inside) and its storage worker.

``--pairs`` times, alternating which goes first (the machine's speed drifts 2-3x within minutes):
the baseline's CPU per state (server + router, the mean of run.sh's two runs) and the station's
(``skyring serve`` + its storage worker), in microseconds per state sent, and their ratio (target
<= 1.5). A station run that lost or dropped a state, or sent below 97 % of the rate, makes its pair
invalid.

    python bench/baseline.py [--rate 20000] [--pairs 3] [--seconds 20] [--shape burst]
        [--baseline-dir ../shared/perf-baseline]

``--shape even`` compares the station fed one state every 1/R s against the baseline's bursts (what
docs/capacity.md reported before 2026-12-18: it charges the station Zenoh's per-batch costs for
every few states). Not a test; results, dated: docs/capacity.md "Station alone".
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)
from pipeline import run_server  # bench/pipeline.py

TARGET_RATIO = 1.5
"""Issue 16 target 1: the station's CPU per state at most 1.5x the minimal pipeline's."""

DEFAULT_BASELINE = Path(__file__).resolve().parents[1].parent / "shared" / "perf-baseline"


def baseline_run(directory: Path, uavs: int) -> dict[str, Any]:
    """One ``run.sh {uavs}x10`` (two runs of 8 s): CPU per state of each, and their mean."""
    proc = subprocess.run(
        ["bash", str(directory / "run.sh"), f"{uavs}x10"], capture_output=True, text=True, timeout=900, check=False
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"run.sh exited {proc.returncode}: {(proc.stderr or proc.stdout)[-1500:]}")
    runs = json.loads(lines[-1])["results"][f"{uavs}x10"]
    us = []
    for r in runs:
        if r["lost"] != 0:
            raise RuntimeError(f"the baseline lost {r['lost']} states")
        us.append((r["srv_cpu_pct"] + r["router_cpu_pct"]) / 100.0 / r["pub_rate"] * 1e6)
    return {
        "us_per_state": statistics.fmean(us),
        "runs_us_per_state": [round(u, 2) for u in us],
        "core": [round((r["srv_cpu_pct"] + r["router_cpu_pct"]) / 100.0, 3) for r in runs],
        "pub_rate": [round(r["pub_rate"]) for r in runs],
    }


def station_run(rate: int, seconds: float, shape: str, ws_clients: int = 10) -> dict[str, Any]:
    """One ``bench/pipeline.py --mode server`` run: the station's CPU per state sent."""
    row = run_server(rate, seconds, 1, None, shape=shape, extra_ws=ws_clients - 1)
    problem = None
    extra = row.get("extra_websockets") or {}
    if row["lost"] != 0 or row["dropped"] != 0:
        problem = f"lost {row['lost']}, dropped {row['dropped']}"
    elif row["sent_per_s"] < 0.97 * rate:
        problem = f"sent {row['sent_per_s']}/s of {rate}/s"
    elif ws_clients > 1 and (extra.get("errors") or not extra.get("min_client_frames")):
        problem = f"the counting WebSocket clients: {extra.get('errors') or 'a client got no frame'}"
    shares = row["cpu_share_of_one_core"]
    core = sum(v for k, v in shares.items() if k == "server" or k.startswith("server/"))
    return {
        "us_per_state": core / row["sent_per_s"] * 1e6,
        "core": round(core, 3),
        "cpu_share_of_one_core": shares,
        "sent_per_s": row["sent_per_s"],
        "ingest_max_lag_s": row["ingest_max_lag_s"],
        "ws_p99_ms": (row.get("websocket") or {}).get("latency_ms_p99"),
        "ws_clients": ws_clients,
        "extra_websockets": extra or None,
        "invalid": problem,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=int, default=20_000, help="states/s, a multiple of 10 (1000-60000)")
    ap.add_argument("--seconds", type=float, default=20.0, help="the station's window, s (5-300)")
    ap.add_argument("--pairs", type=int, default=3, help="baseline/station pairs (3-20)")
    ap.add_argument("--shape", choices=("burst", "even"), default="burst", help="the station's publishers' spacing")
    ap.add_argument("--ws-clients", type=int, default=10, help="the station's WebSocket clients (1-20; baseline: 10)")
    default_dir = Path(os.environ.get("SKYRING_PERF_BASELINE", DEFAULT_BASELINE))
    ap.add_argument("--baseline-dir", type=Path, default=default_dir, help="the minimal pipeline's folder")
    args = ap.parse_args(argv)
    if not (1000 <= args.rate <= 60_000 and args.rate % 10 == 0):
        ap.error("--rate must be a multiple of 10 in [1000, 60000] (rate/10 UAVs at 10 Hz)")
    if not (5 <= args.seconds <= 300 and 3 <= args.pairs <= 20 and 1 <= args.ws_clients <= 20):
        ap.error("--seconds in [5, 300], --pairs in [3, 20], --ws-clients in [1, 20]")
    if not (args.baseline_dir / "run.sh").is_file():
        ap.error(f"no run.sh in --baseline-dir {str(args.baseline_dir)!r} (see ../shared/perf-baseline)")
    pairs: list[dict[str, Any]] = []
    for i in range(args.pairs):
        pair: dict[str, Any] = {"first": "baseline" if i % 2 == 0 else "station", "date": _now()}
        pair["calibration_before"] = calibration()
        try:
            for who in ("baseline", "station") if i % 2 == 0 else ("station", "baseline"):
                pair[who] = (
                    baseline_run(args.baseline_dir, args.rate // 10)
                    if who == "baseline"
                    else station_run(args.rate, args.seconds, args.shape, args.ws_clients)
                )
        except Exception as e:  # a failed run is reported, not hidden
            pair["error"] = f"{type(e).__name__}: {e}"[-2000:]
        pair["calibration_after"] = calibration()
        if "error" not in pair and pair["station"]["invalid"] is None:
            pair["ratio"] = round(pair["station"]["us_per_state"] / pair["baseline"]["us_per_state"], 3)
        for who in ("baseline", "station"):
            if who in pair:
                pair[who]["us_per_state"] = round(pair[who]["us_per_state"], 2)
        sys.stderr.write(f"[baseline] pair {i + 1}: ratio {pair.get('ratio')} {pair.get('error') or ''}\n")
        pairs.append(pair)
    ratios = [p["ratio"] for p in pairs if "ratio" in p]
    out = {
        "date": _now(),
        "rate_per_s": args.rate,
        "shape": args.shape,
        "ws_clients": args.ws_clients,
        "station_seconds": args.seconds,
        "pairs_valid": len(ratios),
        "ratio_station_over_baseline": {
            "median": statistics.median(ratios) if ratios else None,
            "worst": max(ratios) if ratios else None,
        },
        "target_ratio": TARGET_RATIO,
        "meets_target": {
            "median": bool(ratios) and statistics.median(ratios) <= TARGET_RATIO,
            "worst": bool(ratios) and max(ratios) <= TARGET_RATIO,
        },
        "pairs": pairs,
    }
    print(json.dumps(out, indent=2))
    return 0


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


if __name__ == "__main__":
    raise SystemExit(main())
