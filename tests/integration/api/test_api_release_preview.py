"""``POST /api/v1/missions/{id}/release-preview``: the survivors' formation before a release, and the release agrees
(server.services.release_preview; CONTROL_SPEC §9; docs/api.md).

A real app (embedded Zenoh router, SQLite file) and a scripted fleet on real Zenoh that reports
positions on the 300 m circle (tests/integration/api/conftest.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim_core.convergence import predict_convergence
from tests.integration.api.conftest import ScriptedFleet, Station, fly

pytestmark = pytest.mark.timeout(120)

BEARINGS_DEG = {"uav-w1": 20.0, "uav-w2": 100.0, "uav-w3": 200.0, "uav-w4": 300.0}
RING: dict[str, Any] = {
    "name": "what-if-ring",
    "architecture": "ring",
    "uavs": [
        {"id": u, "position_m": [300 * math.cos(math.radians(b)), 300 * math.sin(math.radians(b))],
         "heading_rad": 0.0, "altitude_m": 120.0 + 40 * k}
        for k, (u, b) in enumerate(BEARINGS_DEG.items())
    ],
}  # fmt: skip


def _preview(station: Station, mission_id: str, uav_ids: list[str], role: str = "viewer") -> Any:
    return station.call("POST", f"/api/v1/missions/{mission_id}/release-preview", role, json={"uav_ids": uav_ids})


def test_the_preview_is_the_formation_the_release_makes(station: Station, fleet: ScriptedFleet) -> None:
    fly(station, fleet, RING)
    mid = station.call("POST", "/api/v1/missions", "operator", json=RING).json()["id"]
    _draft = _preview(station, mid, ["uav-w2"])
    assert _draft.status_code == 409 and _draft.json()["code"] == "invalid_state", _draft.text
    r = station.call("POST", f"/api/v1/missions/{mid}/start", "operator", json={"time_scale": 1.0, "lead_s": 0.2})
    assert r.status_code == 200, r.text
    before = station.call("GET", f"/api/v1/missions/{mid}", "viewer").json()
    sent = len(fleet.received)

    r = _preview(station, mid, ["uav-w2"])
    assert r.status_code == 200, r.text
    p = r.json()
    assert station.call("GET", f"/api/v1/missions/{mid}", "viewer").json() == before  # nothing changed
    assert len(fleet.received) == sent  # nothing sent
    assert p["mission_id"] == mid and p["plan_version"] == 1 and p["outcome"] == "replanned"
    assert p["removed"] == ["uav-w2"] and p["error"] is None
    assert p["slot_ids"] == ["uav-w1", "uav-w3", "uav-w4"]
    assert p["theta_d_rad"] == pytest.approx(2 * math.pi / 3) and p["theta_d_deg"] == pytest.approx(120.0)
    assert [(q["uav_id"], q["slot"], q["neighbour_ids"]) for q in p["plans"]] == [
        ("uav-w1", 0, ["uav-w4", "uav-w3"]),
        ("uav-w3", 1, ["uav-w1", "uav-w4"]),
        ("uav-w4", 2, ["uav-w3", "uav-w1"]),
    ]
    assert all(q["changes"] for q in p["plans"])  # every survivor's theta_d changes
    g = p["graph"]
    assert g["kind"] == "ring" and g["ids"] == p["slot_ids"] and g["has_spanning_tree"] is True
    assert sorted(round(re, 9) for re, _im in g["eigenvalues"]) == [0.0, 3.0, 3.0]  # ring of 3: 2 - 2 cos(2 pi k/3)
    assert np.allclose(np.array(g["laplacian"]).sum(axis=1), 0.0)
    # the prediction starts from the positions the survivors report now (on the circle)
    now = np.array([RING["uavs"][i]["position_m"] for i in (0, 2, 3)])
    want = predict_convergence("ring", now, target_m=(0.0, 0.0), radius_m=300.0, nominal_airspeed_mps=20.0,
                               airspeed_delta_max_mps=5.0, spacing_rad=2 * math.pi / 3)  # fmt: skip
    assert p["prediction_from"] == "current positions"
    assert p["predicted_convergence"] == {**want.as_dict(), "stationary_target": True}
    assert p["predicted_convergence"]["capture_s"] < 5.0 and p["predicted_convergence"]["total_s"] > 0

    r = station.call("POST", "/api/v1/uavs/uav-w2/commands", "operator", json={"op": "release"})
    assert r.status_code == 200, r.text
    after = station.call("GET", f"/api/v1/missions/{mid}", "viewer").json()
    assert after["version"] == before["version"] + 1
    assert [(u["uav_id"], u["slot"], u["neighbour_ids"]) for u in after["uavs"]] == [
        (q["uav_id"], q["slot"], q["neighbour_ids"]) for q in p["plans"]
    ]
    assert all(u["spacing_rad"] == pytest.approx(p["theta_d_rad"]) for u in after["uavs"])
    events = station.call("GET", f"/api/v1/missions/{mid}/events", "viewer").json()["events"]
    replanned = [e["detail"] for e in events if e["type"] == "mission.replanned"]
    assert replanned[-1]["version"] == p["plan_version"] + 1 and replanned[-1]["slot_ids"] == p["slot_ids"]
    graph = station.call("GET", f"/api/v1/missions/{mid}/graph", "viewer").json()
    assert graph["edges"] == g["edges"] and graph["eigenvalues"] == g["eigenvalues"]

    # what is refused, with the reason; the mission is left as it was
    r = _preview(station, mid, ["uav-w2"])
    assert r.status_code == 422 and r.json()["code"] == "invalid_value", r.text
    assert "uav-w2 is not in the formation" in r.json()["detail"]
    assert _preview(station, mid, []).status_code == 422
    assert _preview(station, "m-000000000000", ["uav-w1"]).status_code == 404
    everyone = _preview(station, mid, ["uav-w1", "uav-w3", "uav-w4"]).json()
    assert everyone["outcome"] == "aborted" and everyone["slot_ids"] == [] and everyone["graph"] is None
    assert station.call("GET", f"/api/v1/missions/{mid}", "viewer").json()["state"] == "running"
    station.call("POST", f"/api/v1/missions/{mid}/abort", "operator")
