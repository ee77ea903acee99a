"""The control plane never waits on the fleet (issue 16 target 2), with real processes: ``skyring
serve``, two ``skyring agent`` hosts, one of them SIGSTOPped (an overloaded host that answers
nothing) while a mission starts over HTTP.

The start waits for the stopped host's UAVs (``SKYRING_COMMAND_ATTEMPTS`` x ``SKYRING_COMMAND_TIMEOUT_S``);
meanwhile the manager thread goes on: its tick counter grows, another API operation on it (a mission
created) is answered, and ``/metrics`` counts the start as an operation in flight. The start then
answers as before: the UAVs that took it fly, the others are re-planned away, and its events are
stored. No timed assertion: "meanwhile" is the start's answer not being in yet.
"""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.integration.system.conftest import ADMIN_TOKEN, System, wait_until

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

UAVS = ["uav-1", "uav-2", "uav-3", "uav-4"]
STOPPED = ["uav-3", "uav-4"]


def _metric(system: System, name: str) -> float:
    for line in httpx.get(system.base + "/metrics", timeout=10).text.splitlines():
        if line.startswith(name + " "):
            return float(line.rsplit(" ", 1)[1])
    raise AssertionError(f"no {name} in /metrics")


def test_a_start_waiting_on_a_stopped_host_holds_up_neither_the_ticks_nor_the_api(
    system: System, ring_spec: Path
) -> None:
    system.serve({"SKYRING_COMMAND_TIMEOUT_S": "4", "SKYRING_COMMAND_ATTEMPTS": "2"})
    system.agents(ring_spec, {"host-a": ["uav-1", "uav-2"], "host-b": STOPPED})

    def all_active() -> bool:
        fleet = {u["uav_id"]: u["link"] for u in system.api("GET", "/api/v1/uavs")["uavs"]}
        return all(fleet.get(u) == "active" for u in UAVS)

    assert wait_until(all_active, 60), system.all_logs()
    spec = json.loads(ring_spec.read_text())
    mission_id = system.api("POST", "/api/v1/missions", spec)["id"]
    system.procs["host-b"].send_signal(signal.SIGSTOP)
    answer: dict[str, Any] = {}

    def start() -> None:
        r = httpx.post(
            f"{system.base}/api/v1/missions/{mission_id}/start",
            json={"time_scale": 20.0},
            headers={"Authorization": f"Bearer {ADMIN_TOKEN}"},
            timeout=120,
        )
        answer["status"], answer["body"] = r.status_code, r.json()

    try:
        starting = threading.Thread(target=start)
        starting.start()
        assert wait_until(lambda: _metric(system, "skyring_operations_in_flight") >= 1, 30), system.log("server")
        ticks = _metric(system, "skyring_manager_ticks_total")
        other = system.api("POST", "/api/v1/missions", {**spec, "name": "meanwhile"})  # a job on the manager thread
        assert wait_until(lambda: _metric(system, "skyring_manager_ticks_total") >= ticks + 5, 30)
        waiting = starting.is_alive()
        assert waiting, "the start answered before the stopped host's commands ran out: nothing was shown"
        assert other["state"] == "draft"
        starting.join(120)
    finally:
        system.procs["host-b"].send_signal(signal.SIGCONT)
    assert answer.get("status") == 200, answer
    body = answer["body"]
    assert {u: r["outcome"] for u, r in body["results"].items() if u in STOPPED} == dict.fromkeys(STOPPED, "no_reply")
    assert sorted(u["uav_id"] for u in body["mission"]["uavs"]) == ["uav-1", "uav-2"]
    types = [e["type"] for e in system.events(mission_id)]
    assert "mission.started" in types and "mission.replanned" in types
