"""``POST /api/v1/feasibility`` answers the predicted spacing convergence (docs/control_laws.md)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim_core.convergence import predict_convergence
from tests.integration.api.conftest import Station

pytestmark = pytest.mark.timeout(120)

RING: dict[str, Any] = {
    "name": "predict-ring",
    "architecture": "ring",
    "uavs": [
        {"id": "uav-p1", "position_m": [500, 500]},
        {"id": "uav-p2", "position_m": [-500, 500]},
        {"id": "uav-p3", "position_m": [-500, -500]},
    ],
}


def test_feasibility_answers_the_predicted_convergence(station: Station) -> None:
    got = station.call("POST", "/api/v1/feasibility", "viewer", json=RING).json()
    pred = got["predicted_convergence"]
    # the slot order is the ccw order of the start bearings: p1 (45), p2 (135), p3 (225 deg)
    start = np.array([[500.0, 500.0], [-500.0, 500.0], [-500.0, -500.0]])
    want = predict_convergence("ring", start, target_m=(0.0, 0.0), radius_m=300.0, nominal_airspeed_mps=20.0,
                               airspeed_delta_max_mps=5.0)  # fmt: skip
    assert pred == {**want.as_dict(), "stationary_target": True}
    assert pred["lambda_min"] == pytest.approx(2 - 2 * math.cos(2 * math.pi / 3))
    assert 0 < pred["capture_s"] <= pred["total_s"]
    moving = station.call("POST", "/api/v1/feasibility", "viewer",
                          json={**RING, "target": {"position_m": [0, 0], "velocity_mps": [2, 0]}}).json()  # fmt: skip
    assert moving["predicted_convergence"]["stationary_target"] is False
    one = station.call("POST", "/api/v1/feasibility", "viewer", json={**RING, "uavs": RING["uavs"][:1]}).json()
    assert one["feasible"] is True and one["predicted_convergence"] is None
    bad = station.call("POST", "/api/v1/feasibility", "viewer", json={**RING, "standoff_radius_m": -1}).json()
    assert bad["feasible"] is False and bad.get("predicted_convergence") is None
