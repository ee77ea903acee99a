"""What trust costs on the live path (issue 15's benchmark): the authenticated bus and the plausibility
gate on vs off, in one session. Prints one JSON object.

Runs bench/pipeline.py's server mode (``skyring serve`` with its embedded router and storage worker,
synthetic BLOCK publishers of valid states, one WebSocket client) ``--pairs`` times in each arm:

- ``on``: the bus authenticated and access-controlled (``--bus-auth``: per-identity credentials,
  the ACL of docs/operations.md) and the plausibility gate judging every state (the defaults);
- ``off``: ``SKYRING_ZENOH_AUTH=false`` and ``SKYRING_PLAUSIBILITY_GATE=false``.

Arms alternate on, off, off, on, ... so a drift of the machine's speed hits both alike; with
``--concurrent`` each pair's two runs go at once instead (two servers, each at ``--rate``, their
windows opened together), so both see the same machine for the whole window: on a box whose speed
moves 2-3x within minutes (other work on it) that is the comparison that holds. The cost per
state is the station's CPU (``skyring serve``, its router included, and its storage worker) in
microseconds per state sent in the window; each pair gives the ratio on / off (target <= 1.05, i.e.
at most 5 % more CPU). Each run must itself be clean (zero loss, nothing quarantined: the
publishers' states are genuine) or the pair is reported as invalid.

    python bench/trust.py [--rate 20000] [--seconds 20] [--pairs 3] [--concurrent]

Not a test: the machine's speed moves 2-3x within minutes; the ratio, not the absolute figure, is
what this compares. Results, dated: docs/plausibility.md "Cost".
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)
from pipeline import run_server  # bench/pipeline.py

BUDGET = 1.05
"""Issue 15: auth and gate cost at most 5 % more CPU per state."""


def station_us_per_state(row: dict[str, Any]) -> float:
    """The CPU of ``skyring serve`` and its children (the storage worker) per state sent, in us."""
    cpu = sum(v for k, v in row["cpu_share_of_one_core"].items() if k == "server" or k.startswith("server/"))
    return float(cpu / row["sent_per_s"] * 1e6)


def clean(row: dict[str, Any]) -> str | None:
    """Why a run does not count (None: it does)."""
    if "error" in row:
        return str(row["error"])[:400]
    if row["lost"] != 0 or row["dropped"] != 0:
        return f"lost {row['lost']}, dropped {row['dropped']}"
    if row["quarantined"] != 0:
        return f"{row['quarantined']} genuine states quarantined"
    if row["sent_per_s"] < 0.97 * row["rate_target_per_s"]:
        return f"sent {row['sent_per_s']}/s of {row['rate_target_per_s']}/s"
    return None


ARMS: dict[str, tuple[bool, bool]] = {
    "on": (True, True),
    "auth": (True, False),
    "gate": (False, True),
    "none": (False, False),
}
"""The "on" arm's settings (bus_auth, gate) by ``--on``: both (the issue's comparison), or one of them
alone, to tell their costs apart, or neither (an A/A run: two identical stations, so the ratio shows
what the bench itself puts between its two arms); the "off" arm always has neither."""


def run_arm(
    trusting: bool, args: argparse.Namespace, before_window: Callable[[], None] | None = None
) -> dict[str, Any]:
    before = calibration()
    try:
        row = run_server(
            args.rate, args.seconds, args.publishers, None, None, True,
            bus_auth=trusting and ARMS[args.on][0], gate=trusting and ARMS[args.on][1],
            before_window=before_window, shape=args.shape,
        )  # fmt: skip
    except Exception as e:  # a failed run is reported, not hidden
        row = {"error": f"{type(e).__name__}: {e}"}
    row["date"] = datetime.now(UTC).isoformat(timespec="seconds")
    row["calibration"] = {"before": before, "after": calibration()}
    return row


def run_together(args: argparse.Namespace) -> dict[bool, dict[str, Any]]:
    """Both arms at once, their windows opened together (a barrier; a run that fails before its
    window breaks it, so the other does not wait for it)."""
    barrier = threading.Barrier(2, timeout=600)
    rows: dict[bool, dict[str, Any]] = {}

    def arm(trusting: bool) -> None:
        try:
            rows[trusting] = run_arm(trusting, args, barrier.wait)
        finally:
            barrier.abort()  # harmless once both have passed it

    threads = [threading.Thread(target=arm, args=(t,)) for t in (True, False)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=int, default=20_000, help="states/s (1000-60000)")
    ap.add_argument("--seconds", type=float, default=20.0, help="window of each run, s (5-300)")
    ap.add_argument("--pairs", type=int, default=3, help="runs of each arm (3-20)")
    ap.add_argument("--publishers", type=int, default=1, help="publisher processes (1-8)")
    ap.add_argument("--concurrent", action="store_true", help="each pair's two runs at once (module docstring)")
    ap.add_argument("--shape", choices=("even", "burst"), default="even", help="publishers' spacing (pipeline.py)")
    ap.add_argument("--on", choices=sorted(ARMS), default="on", help="what the 'on' arm turns on (ARMS)")
    args = ap.parse_args(argv)
    if not (1000 <= args.rate <= 60_000 and 5 <= args.seconds <= 300 and 3 <= args.pairs <= 20):
        ap.error("--rate in [1000, 60000], --seconds in [5, 300], --pairs in [3, 20]")
    if not 1 <= args.publishers <= 8:
        ap.error("--publishers in [1, 8]")
    pairs = []
    for i in range(args.pairs):
        order = (True, False) if i % 2 == 0 else (False, True)
        rows = run_together(args) if args.concurrent else {trusting: run_arm(trusting, args) for trusting in order}
        on, off = rows[True], rows[False]
        why = {arm: w for arm, r in (("on", on), ("off", off)) if (w := clean(r)) is not None}
        runs = "together" if args.concurrent else ["on" if t else "off" for t in order]
        pair: dict[str, Any] = {"order": runs, "invalid": why or None}
        if not why:
            us_on, us_off = station_us_per_state(on), station_us_per_state(off)
            pair.update(us_on=round(us_on, 2), us_off=round(us_off, 2), ratio=round(us_on / us_off, 4))
        for arm, r in (("on", on), ("off", off)):
            pair[f"{arm}_run"] = {k: r.get(k) for k in ("date", "sent", "stored", "lost", "quarantined",
                                                        "cpu_share_of_one_core", "calibration", "error")}  # fmt: skip
            pair[f"{arm}_run"]["ws_p99_ms"] = (r.get("websocket") or {}).get("latency_ms_p99")
        sys.stderr.write(
            f"[trust] pair {i + 1}: {json.dumps({k: pair.get(k) for k in ('us_on', 'us_off', 'ratio', 'invalid')})}\n"
        )
        pairs.append(pair)
    ratios = [p["ratio"] for p in pairs if "ratio" in p]
    out: dict[str, Any] = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "rate_per_s": args.rate,
        "seconds": args.seconds,
        "concurrent": args.concurrent,
        "shape": args.shape,
        "on_arm": {"bus_auth": ARMS[args.on][0], "plausibility_gate": ARMS[args.on][1]},
        "pairs_valid": len(ratios),
        "station_us_per_state_on": _mw([p["us_on"] for p in pairs if "us_on" in p]),
        "station_us_per_state_off": _mw([p["us_off"] for p in pairs if "us_off" in p]),
        "ratio_on_over_off": _mw(ratios),
        "budget_ratio": BUDGET,
        "meets_budget": {
            "median": bool(ratios) and statistics.median(ratios) <= BUDGET,
            "worst": bool(ratios) and max(ratios) <= BUDGET,
        },
        "pairs": pairs,
    }
    print(json.dumps(out, indent=2))
    return 0


def _mw(xs: list[float]) -> dict[str, float | None]:
    """Median and worst (largest) of ``xs``."""
    return {"median": round(statistics.median(xs), 4) if xs else None, "worst": round(max(xs), 4) if xs else None}


if __name__ == "__main__":
    raise SystemExit(main())
