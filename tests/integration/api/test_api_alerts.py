"""Alerts of a running mission reach its events through the real station: separation with the
distances of the settings (SKYRING_SEPARATION_*), constraint violation, degraded neighbour data,
link stale then lost (issue "Ground station", live mission metrics)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.integration.api.conftest import ScriptedFleet, Station, _fleet, fly, open_station, wait_until

pytestmark = pytest.mark.timeout(90)

SPEC: dict[str, Any] = {
    "name": "alerts",
    "architecture": "ring",
    "uavs": [
        {"id": "uav-s1", "position_m": [300, 0], "altitude_m": 120.0},
        {"id": "uav-s2", "position_m": [0, 300], "altitude_m": 160.0},
        {"id": "uav-s3", "position_m": [-300, 0], "altitude_m": 200.0},
    ],
}


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    """Separation at 150 m horizontal / 50 m vertical instead of the default 50 / 30."""
    path: Path = tmp_path_factory.mktemp("alerts") / "skyring.db"
    yield from open_station(f"sqlite:///{path}", separation_horizontal_m=150.0, separation_vertical_m=50.0)


@pytest.fixture
def fleet(station: Station) -> Iterator[ScriptedFleet]:
    yield from _fleet(station)


def _alerts(station: Station, mission_id: str) -> list[dict[str, Any]]:
    events = station.call("GET", f"/api/v1/missions/{mission_id}/events?type=alert.", "viewer").json()["events"]
    return [{"type": e["type"], **e["detail"]} for e in events]


def test_alerts_of_a_running_mission_are_events(station: Station, fleet: ScriptedFleet) -> None:
    fly(station, fleet, SPEC)
    m = station.call("POST", "/api/v1/missions", "operator", json=SPEC).json()
    r = station.call("POST", f"/api/v1/missions/{m['id']}/start", "operator", json={"time_scale": 1})
    assert r.status_code == 200, r.text

    def report(k: int, *, with_s3: bool = True) -> None:
        common = {"mission_id": m["id"], "mode": "tracking", "t_s": 0.1 * k}
        # 100 m apart horizontally, 20 m vertically: an alert at 150 / 50 m, none at the default 50 / 30
        fleet.publish("uav-s1", 300.0, 0.0, z_m=120.0, slot=0, **common)
        fleet.publish("uav-s2", 300.0, 100.0, z_m=140.0, slot=1, **common)
        if with_s3:  # too fast for the spec (airspeed_max 30 m/s), and missing neighbour data
            fleet.publish("uav-s3", -300.0, 0.0, z_m=200.0, slot=2, airspeed_mps=35.0, degraded=True, **common)

    # The fleet reports at 10 Hz from its own thread, whatever the polling below costs: a loaded
    # machine must not make uav-s1/uav-s2 go stale (they did when the poll loop published).
    s3_reports = threading.Event()
    s3_reports.set()
    stop = threading.Event()

    def reporter() -> None:
        k = 0
        while not stop.wait(0.1):
            k += 1
            report(k, with_s3=s3_reports.is_set())

    thread = threading.Thread(target=reporter, name="alerts-fleet", daemon=True)
    thread.start()
    try:
        _check_alerts(station, m["id"], s3_reports)
    finally:
        stop.set()
        thread.join(timeout=5)


def _check_alerts(station: Station, mission_id: str, s3_reports: threading.Event) -> None:
    def raised() -> set[tuple[str, ...]]:
        return {(a["kind"], *a["uav_ids"]) for a in _alerts(station, mission_id) if a["type"] == "alert.raised"}

    want = {("separation", "uav-s1", "uav-s2"), ("constraint", "uav-s3"), ("degraded", "uav-s3")}
    assert wait_until(lambda: raised() >= want, 15, 0.1), _alerts(station, mission_id)
    sep = next(a for a in _alerts(station, mission_id) if a["kind"] == "separation")
    assert sep["horizontal_m"] == pytest.approx(100.0) and sep["vertical_m"] == pytest.approx(20.0)
    constraint = next(a for a in _alerts(station, mission_id) if a["kind"] == "constraint")
    assert "airspeed 35.00 m/s above max 30 m/s" in constraint["detail"]

    # uav-s3 goes silent: its link alert is raised when stale (> 1 s), then the loss (> 3 s) re-plans
    # the ring without it and the alert says lost before it clears
    s3_reports.clear()

    def link_alerts() -> list[tuple[str, str]]:
        alerts = _alerts(station, mission_id)
        return [(a["type"], a["detail"]) for a in alerts if a["kind"] == "link" and a["uav_ids"] == ["uav-s3"]]

    assert wait_until(lambda: len(link_alerts()) >= 3, 10, 0.1), link_alerts()
    assert link_alerts() == [("alert.raised", "link stale"), ("alert.updated", "link lost"),
                             ("alert.cleared", "left the formation")]  # fmt: skip
