"""Resilience 2: the deployed router killed (SIGKILL) and down 5 s under a running mission (issue 13).

Deployed as an operator would (tests/resilience/fleet.py): ``skyring router``, ``skyring serve`` in
client mode to it, two agent hosts and the target as peers of the router, the paper's 4-UAV ring at
time scale 10. While the station has no router it cannot tell a dead UAV from its dead link
(DESIGN §1): the liveliness DELETEs it gets are no news, its silence neither. The invariants: no
``uav.lost``, no re-plan, no abort; the mission runs with all four UAVs throughout; ``/readyz``
reports the lost router link and recovers; the agents' neighbour links kept flowing (peers,
DESIGN §4), counted from the hosts' stats queryable and from the states a peer of the test hears.
Figures (``RESILIENCE {json}``): ``detect_s`` (kill to ``/readyz`` router check failing),
``outage_s`` (kill to the new router accepting), ``resume_s`` (router accepting to ``/readyz``
ready again with a new state of each UAV heard, all four active), neighbour samples per UAV during the outage.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.integration.system.conftest import System, wait_until
from tests.integration.system.conftest import system as system  # the fixture: every process stopped at the end
from tests.resilience.fleet import UAVS, deployed_fleet, event_types, start_router

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]

TIME_SCALE = 10.0
DOWN_S = 5.0
"""From the kill returning to the restart of the router (wall s)."""
STATE_HZ = 10.0 * TIME_SCALE
"""Wall rate of each UAV's state: every 0.1 s of mission time (uav_agent.engine publish_dt_s)."""


def _ready(system: System) -> dict[str, Any]:
    r = httpx.get(system.base + "/readyz", timeout=5)
    out: dict[str, Any] = r.json()
    out["status"] = r.status_code
    return out


def test_a_router_restart_neither_loses_a_uav_nor_replans_and_the_mission_runs_on(
    system: System, tmp_path: Path, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    with deployed_fleet(system, tmp_path, time_scale=TIME_SCALE) as fleet:
        mid, watcher = fleet.mission_id, fleet.watcher
        linked_before = _ready(system)["checks"].get("router") == "ok"
        before = watcher.neighbour_samples()
        kill_ns = time.time_ns()
        system.kill("router")
        killed = time.monotonic()
        detect_s = None
        if wait_until(lambda: _ready(system)["checks"].get("router") not in (None, "ok"), DOWN_S - 1.0, 0.05):
            detect_s = time.monotonic() - killed
        during = _ready(system)
        time.sleep(max(0.0, DOWN_S - (time.monotonic() - killed)))
        restarted = time.monotonic()
        start_router(system)
        accepting, accepting_ns = time.monotonic(), time.time_ns()

        def resumed() -> bool:
            fleet_now = {u["uav_id"]: u for u in system.api("GET", "/api/v1/uavs")["uavs"]}
            fresh = all(fleet_now[u]["link"] == "active" and fleet_now[u]["last_seen_ns"] > accepting_ns for u in UAVS)
            return fresh and _ready(system)["status"] == 200

        assert wait_until(resumed, 30, 0.05), (_ready(system), system.all_logs())
        resume_s = time.monotonic() - accepting
        after = watcher.neighbour_samples()
        time.sleep(3.0)  # a late uav.lost or re-plan would show by now (lost after 3 s of silence)

        # the station held its links: nobody lost, nothing re-planned, the mission runs with all four
        events = event_types(system, mid, kill_ns)
        m = system.api("GET", f"/api/v1/missions/{mid}")
        # the agents' peer links carried neighbour states all through the outage, undegraded
        down = watcher.between(killed + 0.5, restarted)
        per_uav = {u: [st for st in down if st.uav_id == u] for u in UAVS}
        grown = {u: after[u] - before[u] for u in UAVS}
        span_s = accepting - killed
        figures = {
            "fault": "router SIGKILL",
            "down_s": DOWN_S,
            "detect_s": None if detect_s is None else round(detect_s, 3),
            "outage_s": round(span_s, 3),
            "resume_s": round(resume_s, 3),
            "readyz_during": {"status": during["status"], "router": during["checks"].get("router")},
            "uav_lost": len(events.get("uav.lost", [])),
            "replans": len(events.get("mission.replanned", [])),
            "aborted": len(events.get("mission.aborted", [])),
            "neighbour_samples_grown": grown,
            "states_heard_by_peer_during_outage": {u: len(s) for u, s in per_uav.items()},
        }
        resilience_report(figures)
        assert not events.get("uav.lost"), events.get("uav.lost")
        assert not events.get("mission.replanned"), events.get("mission.replanned")
        assert not events.get("mission.aborted"), events.get("mission.aborted")
        assert m["state"] == "running" and sorted(u["uav_id"] for u in m["uavs"]) == UAVS, m
        assert linked_before, "/readyz had no router check reporting ok before the fault"
        assert detect_s is not None, f"/readyz never reported the lost router link: {during}"
        assert during["status"] == 503 and during["checks"]["zenoh"] == "ok", during
        for u, sts in per_uav.items():
            assert len(sts) >= 0.7 * STATE_HZ * (restarted - killed - 0.5), (u, len(sts))
            assert all(st.mode == "tracking" and st.mission_id == mid for st in sts), u
            assert not any(st.degraded for st in sts), f"{u} lost its neighbours with the router"
        # a ring UAV reads two neighbours at STATE_HZ each: over the outage's span it took in most of them
        for u, n in grown.items():
            assert n >= 0.7 * 2 * STATE_HZ * span_s, (u, n, span_s)
