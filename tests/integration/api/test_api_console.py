"""The API additions the operator console needs (issue 14), on a real ground station (in-process
app + lifespan, embedded Zenoh router, SQLite) with a scripted fleet: whoami, presets, one-use
WebSocket tickets, the events' gap-filling filters, the station channel, per-UAV links in the
live metrics."""

from __future__ import annotations

import time
from typing import Any

from protocol.presets import load_preset, preset_names
from server.hub import messages as wm
from tests.integration.api.conftest import ScriptedFleet, Station, fly, wait_until


def test_whoami_names_the_caller(station: Station) -> None:
    for role in ("viewer", "operator", "admin"):
        me = station.call("GET", "/api/v1/whoami", role).json()
        assert me["role"] == role and isinstance(me["token_id"], str)
    assert station.call("GET", "/api/v1/whoami", "viewer").json()["name"] == "test viewer"
    r = station.call("GET", "/api/v1/whoami", None)
    assert r.status_code == 401 and r.json()["code"] == "unauthorized"


def test_presets_are_listed_and_each_spec_is_accepted_as_a_mission(station: Station) -> None:
    listed = station.call("GET", "/api/v1/presets", "viewer").json()
    assert [p["name"] for p in listed["presets"]] == preset_names() and listed["count"] == len(preset_names())
    one = station.call("GET", "/api/v1/presets/paper-4uav-ring", "viewer").json()
    assert one["spec"] == load_preset("paper-4uav-ring").model_dump(mode="json")
    assert one["duration_s"] == 1000.0
    r = station.call("POST", "/api/v1/missions", "operator", json=one["spec"])
    assert r.status_code == 201, r.text
    missing = station.call("GET", "/api/v1/presets/nope", "viewer")
    assert missing.status_code == 404 and missing.json()["code"] == "not_found"
    assert "known: paper-2uav-moving" in missing.json()["detail"]


def test_a_ws_ticket_logs_in_once(station: Station) -> None:
    r = station.call("POST", "/api/v1/ws-tickets", "viewer")
    assert r.status_code == 201, r.text
    t = r.json()
    assert t["ticket"].startswith("skt_") and t["expires_in_s"] == 30.0
    assert 0 < t["expires_at_ns"] - time.time_ns() <= 31e9
    with station.client.websocket_connect(f"/api/v1/ws?ticket={t['ticket']}") as ws:
        info = ws.receive_json()
        assert info["op"] == "server_info" and info["role"] == "viewer"
        ws.close()
    with station.client.websocket_connect(f"/api/v1/ws?ticket={t['ticket']}") as ws:
        assert ws.receive_json() == wm.error("invalid ticket: unknown, used or expired")
    assert station.call("POST", "/api/v1/ws-tickets", None).status_code == 401


def test_station_channel_and_event_gap_filling(station: Station, fleet: ScriptedFleet) -> None:
    spec = load_preset("paper-4uav-ring").model_dump(mode="json")
    spec["name"] = "console"
    for u in spec["uavs"]:
        u["id"] = u["id"].replace("uav", "uav-c")
    headers = station.auth("viewer")
    with station.client.websocket_connect("/api/v1/ws", headers=headers) as ws:
        assert ws.receive_json()["op"] == "server_info"
        ws.send_json({"op": "subscribe_station"})
        assert ws.receive_json() == wm.station_subscribed()
        fly(station, fleet, spec)  # new UAVs of no mission: uav.discovered on the station channel
        mid = station.call("POST", "/api/v1/missions", "operator", json=spec).json()["id"]
        r = station.call("POST", f"/api/v1/missions/{mid}/start", "operator", json={"time_scale": 10, "lead_s": 0.2})
        assert r.status_code == 200, r.text
        seen: list[dict[str, Any]] = []
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not any(e["event"]["type"] == "mission.started" for e in seen):
            msg = ws.receive_json()
            if msg["op"] == "station_event":
                seen.append(msg)
        discovered = {e["event"]["detail"].get("uav_id") for e in seen if e["event"]["type"] == "uav.discovered"}
        assert {u["id"] for u in spec["uavs"]} <= discovered
        started = next(e for e in seen if e["event"]["type"] == "mission.started")
        assert started["mission_id"] == mid and started["event"]["mission_id"] == mid
        assert all(e["event"]["type"].startswith(("mission.", "uav.")) for e in seen)
        assert all(e["event"]["mission_id"] is None for e in seen if e["event"]["type"].startswith("uav."))
        ws.close()

    # live metrics name each UAV's link
    def links() -> dict[str, Any] | None:
        return station.call("GET", f"/api/v1/missions/{mid}/metrics", "viewer").json().get("link")

    want = {u["id"]: "active" for u in spec["uavs"]}
    assert wait_until(lambda: links() == want, 5, 0.1), links()

    # gap filling: every event after a given id, and a mission-time window
    events = station.call("GET", f"/api/v1/missions/{mid}/events", "viewer").json()["events"]
    assert len(events) >= 1
    first = events[0]["id"]
    after = station.call("GET", f"/api/v1/missions/{mid}/events?after_id={first}", "viewer").json()["events"]
    assert [e["id"] for e in after] == [e["id"] for e in events if e["id"] > first]
    timed = [e for e in events if e["t_s"] is not None]
    t = timed[0]["t_s"]
    window = station.call("GET", f"/api/v1/missions/{mid}/events?since_s={t}&until_s={t}", "viewer").json()
    assert [e["id"] for e in window["events"]] == [e["id"] for e in timed if e["t_s"] == t]
    bad = station.call("GET", f"/api/v1/missions/{mid}/events?since_s=5&until_s=1", "viewer")
    assert bad.status_code == 422 and bad.json()["code"] == "invalid_parameter"
    assert station.call("POST", f"/api/v1/missions/{mid}/abort", "operator").status_code == 200
