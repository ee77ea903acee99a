"""What the station sends one WebSocket subscriber, frame by frame (issue 14): prints one JSON object.

The console bench (``bench/dashboard.py``) without Chromium: a real ``skyring serve`` (temporary
SQLite file, embedded Zenoh router), ``--uavs`` UAVs on 2 agent hosts (10 Hz), one ring mission
started, and one plain WebSocket subscriber of its state channel in this process that records,
per state frame, its arrival (monotonic s) and the rounds it holds (the distinct ``t_s`` of its
samples, ms) — read with a regular expression, not parsed, to stay cheap. From that:

- ``state_frames_per_s`` and the mission-time rounds (0.1 s of ``t_s``) that passed: the rounds
  that reached no frame (``rounds_missing``), the frames holding more than one round
  (``frames_mixed``: a round's late samples beside the next round) and the frames whose newest
  round was already in an earlier frame (``frames_repeated``: late samples alone);
- the gaps between frames (ms: p50, p95, max and how many exceed 1.5 periods) and, around each
  missing round, the gap before the frame that skipped it;
- ``lag_ms``: frame arrival minus its newest round's ``t_s`` (on the mission clock's offset,
  the smallest lag seen taken as 0): how late frames leave relative to one another;
- CPU per process (server with its storage worker, each host) and the load average.

Not a test: on this 2-core machine shared with other work the numbers move with the load average,
which the output records (with ``bench/calibrate.py``'s calibration).

    python bench/ws_rounds.py [--minutes 2] [--uavs 1000]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench.*, tests.integration.system

from bench.calibrate import calibration
from bench.dashboard import ReferenceClient, children, cpu_s, percentile, ring_spec, start_mission
from tests.integration.system.conftest import ADMIN_TOKEN, System

_T_S = re.compile(r'"t_s":(-?[0-9][0-9.eE+-]*)')
ROUND_S = 0.1  # the agents' publish grid of mission time


class RecordingClient(ReferenceClient):
    """The reference client, recording each state frame: (arrival monotonic s, {round ms: samples})."""

    def __init__(self, ws_url: str, token: str, mission_id: str) -> None:
        super().__init__(ws_url, token, mission_id)
        self.recorded: list[tuple[float, dict[int, int]]] = []

    def on_state(self, text: str) -> None:
        now = time.monotonic()
        rounds: dict[int, int] = {}
        for m in _T_S.finditer(text):
            key = round(float(m.group(1)) * 1000)
            rounds[key] = rounds.get(key, 0) + 1
        self.recorded.append((now, rounds))
        self.frames += 1


def analyse(frames: list[tuple[float, dict[int, int]]]) -> dict[str, Any]:
    """The figures of the module docstring from the recorded frames (the first one dropped: partial)."""
    frames = [f for f in frames if f[1]][1:]
    if len(frames) < 3:
        return {"error": f"only {len(frames)} state frames"}
    wall = frames[-1][0] - frames[0][0]
    step = round(ROUND_S * 1000)
    newest = [max(r) for _, r in frames]
    first, last = newest[0], newest[-1]
    expected = set(range(first, last + 1, step))
    sent: set[int] = set()
    for _, r in frames:
        sent.update(r)
    missing = sorted(expected - sent)
    gaps = [(b[0] - a[0]) * 1000 for a, b in itertools.pairwise(frames)]
    seen: set[int] = set()
    repeated = 0
    for k in newest:
        repeated += k in seen
        seen.add(k)
    lags = [t - k / 1000 for (t, _), k in zip(frames, newest, strict=True)]
    base = min(lags)
    lag_ms = sorted((x - base) * 1000 for x in lags)
    before_missing = []
    for k in missing:  # the gap before the first frame whose newest round is past k
        i = next((i for i, n in enumerate(newest) if n > k), None)
        if i:
            before_missing.append(round(gaps[i - 1], 1))
    return {
        "frames": len(frames),
        "wall_s": round(wall, 1),
        "state_frames_per_s": round((len(frames) - 1) / wall, 2),
        "rounds_passed": len(expected),
        "rounds_per_s": round((last - first) / 1000 / wall * (1 / ROUND_S), 2),
        "rounds_missing": len(missing),
        "frames_mixed": sum(1 for _, r in frames if len(r) > 1),
        "frames_repeated": repeated,
        "samples_per_frame_p50": percentile([float(sum(r.values())) for _, r in frames], 0.5),
        "gap_ms": {
            "p50": round(percentile(gaps, 0.5), 1),
            "p95": round(percentile(gaps, 0.95), 1),
            "max": round(max(gaps), 1),
            "over_1.5_periods": sum(1 for g in gaps if g > 150),
            "under_0.5_periods": sum(1 for g in gaps if g < 50),
        },
        "gap_before_a_missing_round_ms": before_missing[:40],
        "lag_ms": {q: round(percentile(lag_ms, v), 1) for q, v in (("p50", 0.5), ("p95", 0.95), ("max", 1.0))},
    }


def run(minutes: float, n: int) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="skyring-ws-rounds-"))
    spec = ring_spec(n)
    spec_path = work / "spec.json"
    spec_path.write_text(spec.model_dump_json())
    ids = [u.id for u in spec.uavs]
    sysm = System(work)
    try:
        mid, active_at_start = start_mission(sysm, spec_path, ids)
        time.sleep(5.0)  # the mission's first rounds
        procs = {"server": children(sysm.procs["server"].pid), "host-a": [sysm.procs["host-a"].pid],
                 "host-b": [sysm.procs["host-b"].pid]}  # fmt: skip
        client = RecordingClient(sysm.base.replace("http", "ws", 1) + "/api/v1/ws", ADMIN_TOKEN, mid)
        client.start()
        cpu0 = {k: cpu_s(v) for k, v in procs.items()}
        t0 = time.monotonic()
        client.join(timeout=minutes * 60)
        client.stop.set()
        wall = time.monotonic() - t0
        cpu1 = {k: cpu_s(v) for k, v in procs.items()}
        client.join(timeout=5.0)
        return {
            "benchmark": "station state frames to one WebSocket subscriber",
            "uavs": n,
            "uavs_active_at_start": active_at_start,
            "agent_hosts": 2,
            "minutes": minutes,
            **({"error": client.error} if client.error else {}),
            **analyse(list(client.recorded)),
            "cpu_cores": {k: round((cpu1[k] - cpu0[k]) / wall, 2) for k in procs},
            "load_average_1min": round(os.getloadavg()[0], 1),
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
    finally:
        for name in reversed(list(sysm.procs)):
            sysm.stop(name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=2.0, help="measurement window (after the mission started)")
    ap.add_argument("--uavs", type=int, default=1000)
    a = ap.parse_args()
    if not (a.minutes > 0 and a.uavs >= 2):
        ap.error("--minutes must be > 0 and --uavs >= 2")
    os.environ["SKYRING_ZENOH_AUTH"] = "false"  # as bench/dashboard.py: the console path, not the bus
    out = run(a.minutes, a.uavs)
    out["calibration"] = calibration()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
