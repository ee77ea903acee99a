"""The API's data paths on SQLite and on PostgreSQL (a fresh schema of this run's scratch
database): telemetry stored from the bus, decimated, exported as CSV, events filtered by type,
the audit trail (issue "Ground station": the store on SQLite and PostgreSQL)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.integration.api.conftest import Station, _fleet, wait_until

pytestmark = pytest.mark.timeout(120)

SPEC: dict[str, Any] = {
    "name": "both-stores",
    "architecture": "chain",
    "uavs": [{"id": "uav-b1", "position_m": [400, 0]}, {"id": "uav-b2", "position_m": [-400, 0]}],
}


def test_telemetry_events_and_audit_on_either_store(any_station: Station) -> None:
    station = any_station
    m = station.call("POST", "/api/v1/missions", "operator", json=SPEC).json()
    fleet_gen = _fleet(station)
    fleet = next(fleet_gen)
    try:
        for i in range(40):
            for k, u in enumerate(("uav-b1", "uav-b2")):
                fleet.publish(u, 300.0 + i, 10.0 * k, mission_id=m["id"], mode="tracking", t_s=0.5 * i, slot=k)
        base = f"/api/v1/missions/{m['id']}/telemetry"
        assert wait_until(lambda: station.call("GET", base, "viewer").json()["count"] == 80, 20)
        one = station.call("GET", f"{base}?uav_id=uav-b2&max_points=4", "viewer").json()
        assert [s["t_s"] for s in one["samples"]] == [0.0, 6.5, 13.0, 19.5]  # stride ceil(39/3) = 13
        assert all(s["uav_id"] == "uav-b2" and s["y_m"] == 10.0 for s in one["samples"])
        win = station.call("GET", f"{base}?since_s=5&until_s=9.5", "viewer").json()
        assert win["count"] == 20 and {s["t_s"] for s in win["samples"]} == {0.5 * i for i in range(10, 20)}
        rows = station.call("GET", f"{base}.csv?uav_id=uav-b1", "viewer").text.splitlines()
        assert len(rows) == 41 and rows[0].startswith("mission_id,uav_id,seq,t_s")
        header = rows[0].split(",")
        last = dict(zip(header, rows[-1].split(","), strict=True))
        assert (last["uav_id"], last["seq"], float(last["x_m"]), last["degraded"]) == ("uav-b1", "39", 339.0, "False")
        # events: the type filter pages over matches only
        for _ in range(3):
            station.call("POST", f"/api/v1/missions/{m['id']}/complete", "operator")  # 409: draft
        audits = station.call("GET", f"/api/v1/missions/{m['id']}/events?type=audit.&limit=2", "viewer").json()
        assert [e["result"] for e in audits["events"]] == ["ok", "409 invalid_state"]  # the create, then a refusal
        trail = station.call("GET", "/api/v1/audit?limit=1000", "admin").json()["events"]
        assert [e["detail"]["route"] for e in trail if e["mission_id"] == m["id"]] == [
            "/api/v1/missions",
            *["/api/v1/missions/{mission_id}/complete"] * 3,
        ]
    finally:
        fleet_gen.close()  # undeclares the scripted UAVs, closes their session
