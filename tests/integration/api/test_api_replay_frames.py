"""Replay-sized data on SQLite and on PostgreSQL (issue 14 API item 7): the stored span of a
mission and its aligned, columnar, byte-bounded frames (``GET .../telemetry/span``,
``GET .../telemetry/frames``), telemetry stored from the bus."""

from __future__ import annotations

from typing import Any

import pytest

from server.services import mission_data
from tests.integration.api.conftest import Station, _fleet, wait_until

pytestmark = pytest.mark.timeout(120)

SPEC: dict[str, Any] = {
    "name": "replay-frames",
    "architecture": "chain",
    "uavs": [{"id": "uav-f1", "position_m": [400, 0]}, {"id": "uav-f2", "position_m": [-400, 0]}],
}


def _error(r: Any, status: int, code: str, needle: str) -> None:
    assert r.status_code == status, r.text
    assert r.json()["code"] == code and needle in r.json()["detail"], r.json()


def test_span_and_aligned_frames_on_either_store(any_station: Station, monkeypatch: pytest.MonkeyPatch) -> None:
    station = any_station
    m = station.call("POST", "/api/v1/missions", "operator", json=SPEC).json()
    base = f"/api/v1/missions/{m['id']}/telemetry"
    empty = station.call("GET", f"{base}/span", "viewer").json()
    assert empty == {"mission_id": m["id"], "first_t_s": None, "last_t_s": None, "samples": 0, "uav_ids": []}
    none = station.call("GET", f"{base}/frames", "viewer").json()
    assert none["t_s"] == [] and none["columns"] == {} and none["next_since_s"] is None
    fleet_gen = _fleet(station)
    fleet = next(fleet_gen)
    try:
        # uav-f1 every 0.1 s for t in [0, 2.9], uav-f2 for t in [0, 0.9]; x_m = 100 t names the sample a frame holds
        for i in range(30):
            for u, n in (("uav-f1", 30), ("uav-f2", 10)):
                if i < n:
                    fleet.publish(u, 10.0 * i, 1.0 if u == "uav-f2" else 0.0, mission_id=m["id"], mode="tracking",
                                  t_s=round(0.1 * i, 1), slot=0 if u == "uav-f1" else 1, range_m=300.0 + i)  # fmt: skip
        assert wait_until(lambda: station.call("GET", f"{base}/span", "viewer").json()["samples"] == 40, 20)
        span = station.call("GET", f"{base}/span", "viewer").json()
        assert (span["first_t_s"], span["last_t_s"], span["uav_ids"]) == (0.0, 2.9, ["uav-f1", "uav-f2"])

        # frames every 0.5 s: frame k holds each UAV's newest sample in [0.5k - 0.25, 0.5k + 0.25)
        f = station.call("GET", f"{base}/frames?since_s=0&until_s=2.5&step_s=0.5", "viewer").json()
        assert f["t_s"] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5] and f["next_since_s"] is None
        assert f["uav_ids"] == ["uav-f1", "uav-f2"] and f["until_s"] == 2.5
        x1, x2 = f["columns"]["x_m"]
        assert x1 == [20.0, 70.0, 120.0, 170.0, 220.0, 270.0]  # the samples at t = 0.2, 0.7, 1.2 ...
        assert x2 == [20.0, 70.0, 90.0, None, None, None]  # uav-f2 ends at t = 0.9
        assert f["columns"]["mode"][0] == ["tracking"] * 6 and f["columns"]["slot"][1][:3] == [1, 1, 1]
        assert f["columns"]["range_m"][0][0] == 302.0 and f["columns"]["degraded"][0][0] is False
        assert set(f["columns"]) == {"x_m", "y_m", "z_m", "heading_rad", "airspeed_mps", "turn_rate_radps",
                                     "range_m", "bearing_rad", "slot", "degraded", "mode"}  # fmt: skip

        # default window: the stored span; on the 0.1 s grid every sample is its own frame
        whole = station.call("GET", f"{base}/frames?step_s=0.1", "viewer").json()
        assert len(whole["t_s"]) == 30 and whole["since_s"] == 0.0
        assert whole["columns"]["x_m"][0] == [10.0 * i for i in range(30)]

        # byte-bounded: with room for 3 UAV-frames a page holds 1 frame of the 2 UAVs, and says where to go on
        monkeypatch.setattr(mission_data, "MAX_FRAME_CELLS", 3)
        page = station.call("GET", f"{base}/frames?since_s=1&until_s=2&step_s=0.5", "viewer").json()
        assert page["t_s"] == [1.0] and page["next_since_s"] == 1.5 and page["until_s"] == 1.0
        assert page["columns"]["x_m"] == [[120.0], [90.0]]

        _error(station.call("GET", f"{base}/frames?since_s=3&until_s=1", "viewer"), 422, "invalid_parameter", "since_s")
        _error(station.call("GET", f"{base}/frames?step_s=0", "viewer"), 422, "invalid_parameter", "step_s")
        _error(station.call("GET", f"{base}/frames?step_s=nan", "viewer"), 422, "invalid_parameter", "step_s")
        _error(station.call("GET", f"{base}/frames?since_s=0&until_s=1e9&step_s=0.01", "viewer"), 422,
               "invalid_parameter", "frames asked for")  # fmt: skip
        assert station.call("GET", "/api/v1/missions/m-nope/telemetry/frames", "viewer").status_code == 404
        assert station.call("GET", "/api/v1/missions/m-nope/telemetry/span", "viewer").status_code == 404
    finally:
        fleet_gen.close()
