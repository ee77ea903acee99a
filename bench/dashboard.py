"""Benchmark of the operator console under load (issue 14): prints one JSON object.

A real ``skyring serve`` (temporary SQLite file, embedded Zenoh router), 1000 UAVs on 2 agent hosts
(``skyring agent --from-spec``, 500 each, 10 Hz), one ring mission started, and Debian's headless
Chromium (/usr/bin/chromium, driven by Playwright) showing it for ``--minutes`` minutes. Measured:

- frame time (ms between ``requestAnimationFrame`` callbacks) p50 / p95 / p99 over the window;
- state frames handled per second (the page's store: ``window.skyringStats()``) and the
  ``dropped`` notices the server sent (frames dropped for this slow client);
- the JS heap (CDP ``Runtime.getHeapUsage``) at 1, 3 and 5 minutes (those within the window) just
  after a full garbage collection (``HeapProfiler.collectGarbage``): the median of
  :data:`HEAP_SAMPLES` such samples 1 s apart (all kept in ``js_heap_samples_mb``, with the events the
  page holds then in ``events_held``), and its growth after the first minute (the warm-up).
  Without the collection the figure is mostly garbage not yet collected
  (2026-12-17: 32.8 / 22.2 / 38.3 MB, down 10 MB between 1 and 3 min): ``js_heap_raw_mb`` keeps it;
- with ``--reference``, the state frames per second a reference client gets (a plain WebSocket
  subscriber in this process that only counts them, on the same mission): what the station sends,
  so that a page short of 10 frames/s is told from a station short of them. Off by default: the
  station then encodes every frame twice, which costs it CPU on these 2 cores;
- CPU per process (user + system seconds per wall second, /proc): server (with its storage worker),
  each agent host, Chromium (all its processes).

Targets (issue 14): p95 frame time <= 50 ms, >= 9.5 state frames/s per subscription, heap growth
< 10 % after warm-up. Not a test: on this 2-core machine shared with other work the numbers move
with the load average, which the output records.

    python bench/dashboard.py [--minutes 5] [--uavs 1000]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from playwright.sync_api import sync_playwright
from websockets.exceptions import WebSocketException
from websockets.sync.client import connect
from websockets.typing import Subprotocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.integration.system: the real processes

from protocol.mission import MissionSpec
from tests.integration.system.conftest import ADMIN_TOKEN, System, wait_until

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"]
TICK = os.sysconf("SC_CLK_TCK")
STARTUP_S = 420.0  # the station ready, then the fleet active: minutes when the machine is loaded
RAF = """() => { window.__ft = []; let last = performance.now();
  function f(now) { window.__ft.push(now - last); last = now; requestAnimationFrame(f); } requestAnimationFrame(f); }"""


def ring_spec(n: int) -> MissionSpec:
    """n UAVs evenly on a circle big enough for ~80 m between neighbours (no separation alerts)."""
    rd = max(300.0, n * 80.0 / (2 * math.pi))
    uavs = [{"id": f"d-{i + 1}", "position_m": [rd * math.cos(2 * math.pi * i / n), rd * math.sin(2 * math.pi * i / n)],
             "heading_rad": 2 * math.pi * i / n + math.pi / 2, "altitude_m": 100.0 + (i % 10) * 10}
            for i in range(n)]  # fmt: skip
    return MissionSpec.model_validate({"name": f"dashboard-{n}", "architecture": "ring", "standoff_radius_m": rd,
                                       "turn_rate_max_radps": 0.3, "uavs": uavs})  # fmt: skip


def cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of these processes (those still alive)."""
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / TICK
    return total


def children(pid: int) -> list[int]:
    """``pid`` and every descendant of it."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        with contextlib.suppress(OSError):
            todo += [int(c) for c in Path(f"/proc/{p}/task/{p}/children").read_text().split()]
    return out


def chromium_pids(exclude: set[int]) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) not in exclude:
            try:
                name = (entry / "stat").read_text().split("(", 1)[1].rsplit(")", 1)[0]
            except OSError:
                continue
            if name.startswith("chrom"):
                pids.append(int(entry.name))
    return pids


class ReferenceClient(threading.Thread):
    """Subscribes to a mission's state channel and counts the state frames it gets (never parses them)."""

    def __init__(self, ws_url: str, token: str, mission_id: str) -> None:
        super().__init__(daemon=True)
        self.url, self.token, self.mission_id = ws_url, token, mission_id
        self.frames = 0
        self.error = ""
        self.stop = threading.Event()

    def on_state(self, text: str) -> None:
        """One state frame received (its JSON text, not parsed)."""
        self.frames += 1

    def run(self) -> None:
        try:
            with connect(
                self.url, subprotocols=[Subprotocol("skyring.v1"), Subprotocol(f"bearer.{self.token}")], max_size=None
            ) as ws:
                ws.recv(timeout=30)  # server_info
                ws.send(
                    json.dumps(
                        {"op": "subscribe", "mission_id": self.mission_id, "channels": ["state"], "max_rate_hz": 10}
                    )
                )
                while not self.stop.is_set():
                    try:
                        text = ws.recv(timeout=1.0)
                    except TimeoutError:
                        continue
                    if isinstance(text, str) and '"op":"state"' in text[:64]:
                        self.on_state(text)
        except (OSError, WebSocketException) as e:  # the figure is then missing, with why; the bench goes on
            self.error = f"{type(e).__name__}: {e}"


HEAP_SAMPLES = 5
"""GC'd heap samples read at each mark, 1 s apart; the mark's figure is their median. One sample moved
by up to 1.3 MB of a 7 MB heap between marks with no trend (2026-12-18, 3 five-minute runs), more than
the 10 % target's 0.7 MB: one sample per mark could not tell growth from that spread."""


def heap_mb(cdp: Any) -> tuple[float, float]:
    """The JS heap in use (MB): as it is, and just after a full garbage collection."""
    raw = cdp.send("Runtime.getHeapUsage")["usedSize"] / 1e6
    cdp.send("HeapProfiler.collectGarbage")
    return raw, cdp.send("Runtime.getHeapUsage")["usedSize"] / 1e6


def heap_mark(cdp: Any, page: Any) -> tuple[float, list[float], float, int]:
    """At one mark: the median of :data:`HEAP_SAMPLES` GC'd samples, the samples, the first raw
    figure, and the events the page holds then (its bounded history fills over the first minutes)."""
    raws, gcd = [], []
    for i in range(HEAP_SAMPLES):
        if i:
            time.sleep(1.0)
        raw, after = heap_mb(cdp)
        raws.append(raw)
        gcd.append(after)
    return statistics.median(gcd), gcd, raws[0], int(page.evaluate("window.skyringStats()").get("events", -1))


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))] if s else math.nan


def start_mission(sysm: System, spec_path: Path, ids: list[str]) -> tuple[str, int]:
    """``skyring serve``, the UAVs of ``ids`` on 2 agent hosts (half each), and the ring mission of
    ``spec_path`` started at time scale 1 once 99 % of them are active: (mission id, UAVs active then)."""
    n = len(ids)
    try:
        sysm.serve()
    except AssertionError:  # not ready in the 60 s the tests allow: on a loaded machine, wait longer
        if not wait_until(lambda: httpx.get(sysm.base + "/readyz", timeout=10).status_code == 200, STARTUP_S):
            raise
    sysm.agents(spec_path, {"host-a": ids[: n // 2], "host-b": ids[n // 2 :]})
    headers = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    seen = {"active": 0}

    def active() -> int:
        uavs = httpx.get(sysm.base + "/api/v1/uavs", headers=headers, timeout=30).json()["uavs"]
        seen["active"] = sum(1 for u in uavs if u["link"] == "active")
        return seen["active"]

    # Under load (averages above 20 on these 2 cores) a few of the 1000 flap stale / active for
    # minutes: 99 % active at once is the start, and the output says how many were.
    if not wait_until(lambda: active() >= math.ceil(0.99 * n), STARTUP_S):
        raise RuntimeError(f"only {seen['active']} of {n} UAVs active: {sysm.all_logs()[-2000:]}")
    mid: str = sysm.api("POST", "/api/v1/missions", json.loads(spec_path.read_text()), timeout_s=120)["id"]
    sysm.api("POST", f"/api/v1/missions/{mid}/start", {"time_scale": 1.0}, timeout_s=STARTUP_S)
    return mid, seen["active"]


def run(minutes: float, n: int, reference: bool = False) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="skyring-dashboard-"))
    spec = ring_spec(n)
    spec_path = work / "spec.json"
    spec_path.write_text(spec.model_dump_json())
    ids = [u.id for u in spec.uavs]
    sysm = System(work)
    others = set(chromium_pids(set()))
    try:
        mid, active_at_start = start_mission(sysm, spec_path, ids)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
            page = browser.new_context(viewport={"width": 1600, "height": 900}).new_page()
            page.goto(f"{sysm.base}/#/mission/{mid}/fleet")
            page.get_by_label("Access token").fill(ADMIN_TOKEN)
            page.get_by_role("button", name="Sign in").click()
            page.wait_for_function(f"() => window.skyringStats && window.skyringStats().uavs >= {n}", timeout=120_000)
            cdp = page.context.new_cdp_session(page)
            page.evaluate(RAF)
            procs = {"server": children(sysm.procs["server"].pid), "host-a": [sysm.procs["host-a"].pid],
                     "host-b": [sysm.procs["host-b"].pid], "chromium": chromium_pids(others)}  # fmt: skip
            cpu0 = {k: cpu_s(v) for k, v in procs.items()}
            ref = ReferenceClient(sysm.base.replace("http", "ws", 1) + "/api/v1/ws", ADMIN_TOKEN, mid)
            if reference:
                ref.start()
                time.sleep(2.0)  # subscribed
            s0 = page.evaluate("window.skyringStats()")
            r0 = ref.frames
            t0 = time.monotonic()
            heap: dict[str, float] = {}
            heap_raw: dict[str, float] = {}
            heap_samples: dict[str, list[float]] = {}
            events_held: dict[str, int] = {}

            def mark(key: str) -> None:
                heap[key], samples, heap_raw[key], events_held[key] = heap_mark(cdp, page)
                heap_samples[key] = [round(x, 2) for x in samples]

            marks = [m for m in (1, 3, 5) if m <= minutes + 1e-9]
            while (elapsed := time.monotonic() - t0) < minutes * 60:
                for m in marks:
                    if f"{m}min" not in heap and elapsed >= m * 60 - 1:
                        mark(f"{m}min")
                time.sleep(1.0)
            for m in marks:
                if f"{m}min" not in heap:
                    mark(f"{m}min")
            wall = time.monotonic() - t0
            s1 = page.evaluate("window.skyringStats()")
            ref_rate = (ref.frames - r0) / wall
            ref.stop.set()
            cpu1 = {k: cpu_s(v) for k, v in procs.items()}
            frames: list[float] = page.evaluate("window.__ft")
            browser.close()
        rate = (s1["stateFrames"] - s0["stateFrames"]) / wall
        growth = (heap[f"{marks[-1]}min"] / heap["1min"] - 1) * 100 if len(marks) > 1 else None
        ft = {"p50": percentile(frames, 0.5), "p95": percentile(frames, 0.95), "p99": percentile(frames, 0.99)}
        return {
            "benchmark": "operator console, live mission",
            "uavs": n,
            "uavs_active_at_start": active_at_start,
            "agent_hosts": 2,
            "minutes": minutes,
            "frames_sampled": len(frames),
            "frame_time_ms": {k: round(v, 1) for k, v in ft.items()},
            "frame_time_mean_ms": round(statistics.fmean(frames), 1) if frames else None,
            "state_frames_per_s": round(rate, 2),
            "reference_client_state_frames_per_s": (ref.error or round(ref_rate, 2)) if reference else None,
            "dropped": s1["framesDropped"] - s0["framesDropped"],
            "js_heap_mb": {k: round(v, 1) for k, v in heap.items()},
            "js_heap_raw_mb": {k: round(v, 1) for k, v in heap_raw.items()},
            "js_heap_samples_mb": heap_samples,
            "events_held": events_held,
            "heap_growth_after_warmup_pct": None if growth is None else round(growth, 1),
            "cpu_cores": {k: round((cpu1[k] - cpu0[k]) / wall, 2) for k in procs},
            "load_average_1min": round(os.getloadavg()[0], 1),
            "targets": {
                "p95_frame_ms<=50": ft["p95"] <= 50,
                "state_frames_per_s>=9.5": rate >= 9.5,
                "heap_growth<10%": None if growth is None else growth < 10,
            },
        }
    finally:
        for name in reversed(list(sysm.procs)):
            sysm.stop(name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0, help="measurement window (after the page shows every UAV)")
    ap.add_argument("--uavs", type=int, default=1000)
    ap.add_argument(
        "--reference", action="store_true", help="also count the state frames a plain WebSocket client gets"
    )
    a = ap.parse_args()
    if not (a.minutes > 0 and a.uavs >= 2):
        ap.error("--minutes must be > 0 and --uavs >= 2")
    # the console is measured here, not the bus: its processes run unauthenticated, as in the test
    # suite (tests/conftest.py); bench/pipeline.py --bus-auth measures the authenticated bus
    os.environ["SKYRING_ZENOH_AUTH"] = "false"
    print(json.dumps(run(a.minutes, a.uavs, a.reference), indent=2))


if __name__ == "__main__":
    main()
