"""Every route's status codes and exact error bodies, and the mission lifecycle over the API (DESIGN §5).

A real app (embedded Zenoh router, SQLite file) and a scripted fleet on real Zenoh
(tests/integration/api/conftest.py). One error shape everywhere: ``{"detail", "code"}``.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

from server.api.routes.health import METRICS_EXAMPLE
from server.api.routes.mission_data import CSV_EXAMPLE
from tests.integration.api.conftest import ScriptedFleet, Station, fly, wait_until

RING: dict[str, Any] = {
    "name": "api-ring",
    "architecture": "ring",
    "uavs": [
        {"id": "uav-r1", "position_m": [500, 500], "heading_rad": 0.0, "altitude_m": 120.0},
        {"id": "uav-r2", "position_m": [-500, 500], "heading_rad": 0.0, "altitude_m": 160.0},
        {"id": "uav-r3", "position_m": [-500, -500], "heading_rad": 0.0, "altitude_m": 200.0},
    ],
}


def _spec(**changes: Any) -> dict[str, Any]:
    spec = copy.deepcopy(RING)
    spec.update(changes)
    return spec


def _error(r: Any, status: int, code: str, *needles: str) -> None:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) >= {"detail", "code"}
    assert body["code"] == code, body
    for n in needles:
        assert n in body["detail"], body


def _create(station: Station, spec: dict[str, Any] | None = None) -> dict[str, Any]:
    r = station.call("POST", "/api/v1/missions", "operator", json=spec or RING)
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out


# -- missions: create / read ------------------------------------------------------------------
def test_create_returns_the_draft_with_its_spec(station: Station) -> None:
    m = _create(station)
    assert m["state"] == "draft" and m["architecture"] == "ring" and m["uavs"] == []
    assert m["spec"]["uavs"][0]["id"] == "uav-r1" and m["spec"]["standoff_radius_m"] == 300.0
    assert m["version"] == 1 and m["target_id"] == "target-1"
    got = station.call("GET", f"/api/v1/missions/{m['id']}", "viewer").json()
    assert got == m
    listed = station.call("GET", "/api/v1/missions?state=draft", "viewer").json()
    assert m["id"] in [x["id"] for x in listed["missions"]]


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        (_spec(architecture="star"), "architecture"),
        (_spec(uavs=[]), "uavs"),
        (_spec(standoff_radius_m=-5), "standoff_radius_m"),
        (_spec(nominal_airspeed_mps=29.0), "airspeed_max"),  # v0 + dV > vmax (CONTROL_SPEC §8)
        (_spec(turn_rate_max_radps=0.05), "turn"),  # (v0 + dV)/rd > turn rate limit
        (_spec(uavs=[RING["uavs"][0], RING["uavs"][0]]), "duplicate"),
        (_spec(bogus_field=1), "bogus_field"),
        (_spec(uavs=[{"id": "uav-x", "position_m": [0.5, 0], "heading_rad": 0, "altitude_m": 100}]), "target"),
    ],
)
def test_invalid_specs_are_422_with_the_violated_condition(station: Station, body: Any, needle: str) -> None:
    r = station.call("POST", "/api/v1/missions", "operator", json=body)
    _error(r, 422, "invalid_body")
    assert needle.lower() in r.json()["detail"].lower(), r.json()


@pytest.mark.parametrize(
    "raw", [b"{not json", b"[1, 2]", b'{"name": "x", "standoff_radius_m": NaN}', b"", b'"just a string"']
)
def test_malformed_bodies_are_422_never_500(station: Station, raw: bytes) -> None:
    r = station.client.post(
        "/api/v1/missions", content=raw, headers={**station.auth("operator"), "Content-Type": "application/json"}
    )
    _error(r, 422, "invalid_body")


def test_unknown_missions_are_404(station: Station) -> None:
    for method, path in [
        ("GET", "/api/v1/missions/m-nope"),
        ("POST", "/api/v1/missions/m-nope/start"),
        ("POST", "/api/v1/missions/m-nope/abort"),
        ("DELETE", "/api/v1/missions/m-nope"),
        ("GET", "/api/v1/missions/m-nope/graph"),
        ("GET", "/api/v1/missions/m-nope/telemetry"),
        ("GET", "/api/v1/missions/m-nope/events"),
        ("GET", "/api/v1/missions/m-nope/metrics"),
    ]:
        _error(station.call(method, path, "admin"), 404, "not_found", "m-nope")
    _error(station.call("GET", "/api/v1/missions/Bad%20Id!", "viewer"), 404, "not_found")


@pytest.mark.parametrize(
    ("query", "needle"),
    [
        ("state=flying", "state"),
        ("limit=0", "limit"),
        ("limit=100001", "limit"),
        ("offset=-1", "offset"),
        ("offset=44910160099298326347776", "offset"),
    ],
)
def test_bad_list_parameters_are_422(station: Station, query: str, needle: str) -> None:
    _error(station.call("GET", f"/api/v1/missions?{query}", "viewer"), 422, "invalid_parameter", needle)


def test_unknown_routes_and_methods_use_the_error_shape(station: Station) -> None:
    _error(station.call("GET", "/api/v1/nothing-here", "viewer"), 404, "not_found", "/api/v1/nothing-here")
    _error(station.call("PUT", "/api/v1/missions", "admin"), 405, "method_not_allowed", "PUT")


# -- lifecycle ---------------------------------------------------------------------------------
def test_start_without_any_uav_answering_is_409_with_a_result_per_uav(station: Station) -> None:
    m = _create(station)
    r = station.call("POST", f"/api/v1/missions/{m['id']}/start", "operator", json={"time_scale": 10})
    _error(r, 409, "start_failed", "no UAV acked")
    results = r.json()["results"]
    assert sorted(results) == ["uav-r1", "uav-r2", "uav-r3"]
    assert all(x["outcome"] == "no_reply" for x in results.values())
    assert station.call("GET", f"/api/v1/missions/{m['id']}", "viewer").json()["state"] == "draft"


@pytest.mark.parametrize(
    ("body", "needle"), [({"time_scale": 0}, "time_scale"), ({"time_scale": 5000}, "time_scale"),
                         ({"lead_s": -1}, "lead_s"), ({"extra": 1}, "extra")],
)  # fmt: skip
def test_bad_start_bodies_are_422(station: Station, body: Any, needle: str) -> None:
    m = _create(station)
    _error(
        station.call("POST", f"/api/v1/missions/{m['id']}/start", "operator", json=body), 422, "invalid_body", needle
    )


def test_full_lifecycle_with_a_scripted_fleet(station: Station, fleet: ScriptedFleet) -> None:
    spec = _spec(name="lifecycle", uavs=[{**u, "id": u["id"].replace("r", "l")} for u in RING["uavs"]])
    fly(station, fleet, spec)
    m = _create(station, spec)
    mid = m["id"]
    r = station.call("POST", f"/api/v1/missions/{mid}/start", "operator", json={"time_scale": 10, "lead_s": 0.5})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["mission"]["state"] == "running"
    assert [u["uav_id"] for u in out["mission"]["uavs"]] == ["uav-l1", "uav-l2", "uav-l3"]  # CCW by bearing
    assert all(math.isclose(u["spacing_deg"], 120.0) for u in out["mission"]["uavs"])
    assert {k: v["outcome"] for k, v in out["results"].items()} == {u: "ok" for u in ["uav-l1", "uav-l2", "uav-l3"]}
    assert out["mission"]["time_scale"] == 10 and out["mission"]["t0_ns"] > 0
    assert [e["type"] for e in out["events"]] == ["mission.started"]

    # the running mission cannot be started again nor deleted
    _error(station.call("POST", f"/api/v1/missions/{mid}/start", "operator"), 409, "invalid_state", "running")
    _error(station.call("DELETE", f"/api/v1/missions/{mid}", "operator"), 409, "invalid_state", "running")

    # the graph: ring over the slot order, Laplacian rows sum to 0, spanning tree
    g = station.call("GET", f"/api/v1/missions/{mid}/graph", "viewer").json()
    assert g["kind"] == "ring" and g["slot_ids"] == ["uav-l1", "uav-l2", "uav-l3"]
    lap = np.array(g["laplacian"])
    assert np.allclose(lap.sum(axis=1), 0.0) and g["has_spanning_tree"] is True
    assert g["in_degree"] == [2, 2, 2]

    # a command to a UAV of the mission; a refusal is 409 with the agent's reason
    r = station.call("POST", "/api/v1/uavs/uav-l2/commands", "operator", json={"op": "hold"})
    assert r.status_code == 200 and r.json()["outcome"] == "ok" and r.json()["mode"] == "hold", r.text
    fleet.refuse[("uav-l2", "resume")] = "not holding"
    _error(station.call("POST", "/api/v1/uavs/uav-l2/commands", "operator", json={"op": "resume"}),
           409, "command_refused", "not holding")  # fmt: skip

    # release takes the UAV out of the formation: the ring is re-planned to 2 UAVs
    r = station.call("POST", "/api/v1/uavs/uav-l3/commands", "operator", json={"op": "release"})
    assert r.status_code == 200, r.text
    m2 = station.call("GET", f"/api/v1/missions/{mid}", "viewer").json()
    assert [u["uav_id"] for u in m2["uavs"]] == ["uav-l1", "uav-l2"]
    assert all(math.isclose(u["spacing_deg"], 180.0) for u in m2["uavs"])

    # the fleet view (rebuilt every manager tick) names the running missions each UAV flies
    def missions_flown() -> dict[str, list[str]]:
        view = station.call("GET", "/api/v1/uavs", "viewer").json()["uavs"]
        return {u["uav_id"]: u["missions"] for u in view if u["uav_id"] in ("uav-l1", "uav-l2", "uav-l3")}

    want = {"uav-l1": [mid], "uav-l2": [mid], "uav-l3": []}  # released: in no formation
    assert wait_until(lambda: missions_flown() == want, 5, 0.05), missions_flown()
    types = [e["type"] for e in station.call("GET", f"/api/v1/missions/{mid}/events", "viewer").json()["events"]]
    assert "uav.removed" in types and "mission.replanned" in types

    # abort, then delete; the audit trail stays
    r = station.call("POST", f"/api/v1/missions/{mid}/abort", "operator")
    assert r.status_code == 200 and r.json()["mission"]["state"] == "aborted"
    assert {c.op for c in fleet.received if c.op == "abort"} == {"abort"}
    assert station.call("DELETE", f"/api/v1/missions/{mid}", "operator").status_code == 204
    _error(station.call("GET", f"/api/v1/missions/{mid}", "viewer"), 404, "not_found")


def test_join_errors_name_the_reason(station: Station, fleet: ScriptedFleet) -> None:
    m = _create(station)
    _error(station.call("POST", f"/api/v1/missions/{m['id']}/uavs", "operator", json={"uav_id": "uav-never"}),
           409, "join_refused", "has not reported a state")  # fmt: skip
    _error(station.call("POST", f"/api/v1/missions/{m['id']}/uavs", "operator", json={"uav_id": "uav-r1"}),
           409, "join_refused", "already in mission")  # fmt: skip
    _error(station.call("POST", f"/api/v1/missions/{m['id']}/uavs", "operator", json={}), 422, "invalid_body", "uav_id")
    fleet.add("uav-j9")
    assert wait_until(lambda: (fleet.publish("uav-j9", 0.0, 700.0), station.call(
        "GET", "/api/v1/uavs/uav-j9", "viewer").status_code == 200)[1], 10, 0.2)  # fmt: skip
    r = station.call("POST", f"/api/v1/missions/{m['id']}/uavs", "operator", json={"uav_id": "uav-j9"})
    assert r.status_code == 200, r.text
    assert [u["id"] for u in r.json()["mission"]["spec"]["uavs"]][-1] == "uav-j9"


# -- uavs --------------------------------------------------------------------------------------
def test_uav_routes_errors(station: Station) -> None:
    _error(station.call("GET", "/api/v1/uavs/uav-none", "viewer"), 404, "not_found", "uav-none")
    _error(station.call("POST", "/api/v1/uavs/uav-none/commands", "operator", json={"op": "hold"}),
           404, "not_found", "uav-none")  # fmt: skip
    _error(station.call("POST", "/api/v1/uavs/uav-none/commands", "operator", json={"op": "explode"}),
           422, "invalid_body", "op")  # fmt: skip


def test_a_command_nobody_answers_is_504(station: Station, fleet: ScriptedFleet) -> None:
    assert wait_until(lambda: (fleet.publish("uav-mute", 900.0, 0.0), station.call(
        "GET", "/api/v1/uavs/uav-mute", "viewer").status_code == 200)[1], 10, 0.2)  # fmt: skip
    r = station.call("POST", "/api/v1/uavs/uav-mute/commands", "operator", json={"op": "hold"})
    _error(r, 504, "no_reply", "uav-mute")
    u = station.call("GET", "/api/v1/uavs/uav-mute", "viewer").json()
    assert u["link"] in ("active", "stale") and u["samples"] >= 1 and u["last_state"]["x_m"] == 900.0


# -- telemetry, events, metrics ----------------------------------------------------------------
def test_telemetry_parameters(station: Station) -> None:
    m = _create(station)
    base = f"/api/v1/missions/{m['id']}/telemetry"
    _error(station.call("GET", f"{base}?since_s=10&until_s=5", "viewer"), 422, "invalid_parameter", "since_s")
    _error(station.call("GET", f"{base}?max_points=1", "viewer"), 422, "invalid_parameter", "max_points")
    _error(station.call("GET", f"{base}?since_s=nan", "viewer"), 422, "invalid_parameter", "since_s")
    ok = station.call("GET", f"{base}?max_points=10", "viewer").json()
    assert ok == {"mission_id": m["id"], "count": 0, "max_points": 10, "samples": []}
    csv = station.call("GET", f"/api/v1/missions/{m['id']}/telemetry.csv", "viewer")
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines()[0].startswith("mission_id,uav_id,seq,t_s")


def test_stored_telemetry_is_decimated_and_exported(station: Station, fleet: ScriptedFleet) -> None:
    for i in range(50):
        fleet.publish("uav-tm", 300.0 + i, 0.0, mission_id="m-telemetry", mode="tracking", t_s=float(i))

    def stored() -> int:
        r = station.call("GET", "/api/v1/missions/m-telemetry/telemetry", "viewer")
        return -1 if r.status_code != 200 else int(r.json()["count"])

    # telemetry of a mission this store never had is kept but not served by mission
    assert stored() == -1
    m = _create(station)
    for i in range(50):
        fleet.publish("uav-tm2", 300.0 + i, 0.0, mission_id=m["id"], mode="tracking", t_s=float(i))
    base = f"/api/v1/missions/{m['id']}/telemetry"
    assert wait_until(lambda: station.call("GET", base, "viewer").json()["count"] == 50, 10)
    dec = station.call("GET", f"{base}?max_points=5", "viewer").json()
    assert [s["t_s"] for s in dec["samples"]] == [0.0, 13.0, 26.0, 39.0, 49.0]  # stride ceil(49/4) = 13, + last
    win = station.call("GET", f"{base}?since_s=10&until_s=19", "viewer").json()
    assert win["count"] == 10 and win["samples"][0]["x_m"] == 310.0
    rows = station.call("GET", f"/api/v1/missions/{m['id']}/telemetry.csv", "viewer").text.splitlines()
    assert len(rows) == 51
    # the OpenAPI example is the export's own header and a row of the same shape
    example = CSV_EXAMPLE.splitlines()
    assert example[0] == rows[0] and len(example) == 2
    got, shown = rows[1].split(","), example[1].split(",")
    assert len(got) == len(shown) == len(rows[0].split(","))
    degraded = rows[0].split(",").index("degraded")
    assert got[degraded] == shown[degraded] == "False"
    metrics = station.call("GET", f"/api/v1/missions/{m['id']}/metrics", "viewer").json()
    assert metrics["stored_samples"] == {"uav-tm2": 50} and metrics["live"] is False


def test_prometheus_counters_follow_the_ingest(station: Station, fleet: ScriptedFleet) -> None:
    def value(name: str) -> float:
        for line in station.call("GET", "/metrics", None).text.splitlines():
            if line.startswith(name + " "):
                return float(line.split()[1])
        raise AssertionError(f"{name} not in /metrics")

    scrape = station.call("GET", "/metrics", None).text
    for line in METRICS_EXAMPLE.splitlines():  # the OpenAPI example: real names, labels, help and types
        head = line if line.startswith("#") else line.rsplit(" ", 1)[0] + " "
        assert head in scrape, line
    before_rx, before_gaps = value("skyring_telemetry_received_total"), value("skyring_telemetry_gaps_total")
    before_bad = value("skyring_telemetry_malformed_total")
    for _ in range(5):
        fleet.publish("uav-prom", 0.0, 400.0)
    fleet._seq["uav-prom"] += 3  # three samples lost on the way
    fleet.publish("uav-prom", 0.0, 400.0)
    fleet.session.put("skyring/uav/uav-prom/state", b"{garbage")
    assert wait_until(lambda: value("skyring_telemetry_received_total") >= before_rx + 7, 10)
    assert value("skyring_telemetry_gaps_total") == before_gaps + 3
    assert value("skyring_telemetry_malformed_total") == before_bad + 1
    assert wait_until(lambda: value("skyring_telemetry_written_total") >= value("skyring_telemetry_received_total")
                      - value("skyring_telemetry_malformed_total"), 10)  # fmt: skip
    assert value("skyring_telemetry_dropped_total") == 0


# -- feasibility and health --------------------------------------------------------------------
def test_feasibility_reports_errors_and_warnings_without_creating(station: Station) -> None:
    n_before = station.call("GET", "/api/v1/missions", "viewer").json()["count"]
    ok = station.call("POST", "/api/v1/feasibility", "viewer", json=RING).json()
    assert ok["feasible"] is True and ok["errors"] == [] and math.isclose(ok["spacing_deg"], 120.0)
    assert ok["slot_order"] == ["uav-r1", "uav-r2", "uav-r3"]
    bad = station.call("POST", "/api/v1/feasibility", "viewer", json=_spec(nominal_airspeed_mps=29.0)).json()
    assert bad["feasible"] is False and any("airspeed" in e["msg"] for e in bad["errors"])
    _error(station.call("POST", "/api/v1/feasibility", "viewer", json=[1, 2]), 422, "invalid_body")
    assert station.call("GET", "/api/v1/missions", "viewer").json()["count"] == n_before


def test_health_readiness_and_openapi(station: Station) -> None:
    assert station.call("GET", "/healthz", None).json()["status"] == "ok"
    ready = station.call("GET", "/readyz", None).json()
    checks = {"store", "zenoh", "router", "writer", "manager", "recovery"}
    assert ready["ready"] is True and set(ready["checks"]) == checks
    assert ready["checks"]["router"] == "ok"  # the embedded router: always
    schema = station.call("GET", "/openapi.json", None).json()
    paths = schema["paths"]
    for p in ["/api/v1/missions", "/api/v1/missions/{mission_id}/start", "/api/v1/missions/{mission_id}/graph",
              "/api/v1/missions/{mission_id}/telemetry.csv", "/api/v1/uavs/{uav_id}/commands", "/api/v1/feasibility",
              "/api/v1/tokens", "/healthz", "/readyz", "/metrics"]:  # fmt: skip
        assert p in paths, p
    comps = schema["components"]["schemas"]

    def has_example(node: Any, depth: int = 0) -> bool:
        if isinstance(node, dict):
            if "example" in node or "examples" in node:
                return True
            if "$ref" in node and depth < 3:
                return has_example(comps.get(node["$ref"].rsplit("/", 1)[-1], {}), depth + 1)
            return any(has_example(v, depth) for v in node.values())
        return isinstance(node, list) and any(has_example(v, depth) for v in node)

    for path, ops in paths.items():
        for method, op in ops.items():
            ok = {code: r for code, r in op["responses"].items() if code in ("200", "201", "204")}
            assert ok, path
            for code, r in ok.items():  # every success with a body shows an example of it
                assert code == "204" or has_example(r.get("content")), (method, path, code)
            if "requestBody" in op:
                assert has_example(op["requestBody"]), (method, path, "body")
    assert "bearer" in str(schema["components"].get("securitySchemes", {})).lower()
    # a 422 is documented with the body it has (the one error shape), never FastAPI's default
    assert "HTTPValidationError" not in str(schema)
    with_422 = [(p, m) for p, ops in paths.items() for m, op in ops.items() if "422" in op["responses"]]
    assert len(with_422) >= 15
    for p, m in with_422:
        assert paths[p][m]["responses"]["422"]["content"]["application/json"]["schema"] == {
            "$ref": "#/components/schemas/ErrorBody"
        }, (m, p)


# (method, path, body, status, code, exact detail); {m} is a fresh draft mission
EXACT_ERRORS: list[tuple[str, str, Any, int, str, str]] = [
    ("POST", "/api/v1/missions/m-nope/complete", None, 404, "not_found", "no mission 'm-nope'"),
    ("POST", "/api/v1/missions/{m}/complete", None, 409, "invalid_state",
     "cannot complete mission '{m}': it is draft (needs running)"),
    ("POST", "/api/v1/missions/m-nope/uavs", {"uav_id": "uav-x"}, 404, "not_found", "no mission 'm-nope'"),
    ("POST", "/api/v1/missions/{m}/uavs", {"uav_id": "uav-x"}, 409, "join_refused",
     "uav-x has not reported a state: its position is unknown"),
    ("GET", "/api/v1/missions/m-nope/telemetry.csv", None, 404, "not_found", "no mission 'm-nope'"),
    ("GET", "/api/v1/missions/{m}/telemetry.csv?since_s=5&until_s=1", None, 422, "invalid_parameter",
     "since_s (5.0) is after until_s (1.0)"),
    ("GET", "/api/v1/missions/{m}/telemetry.csv?since_s=inf", None, 422, "invalid_parameter",
     "query.since_s: Input should be a finite number"),
    ("GET", "/api/v1/missions/m-nope/events", None, 404, "not_found", "no mission 'm-nope'"),
    ("GET", "/api/v1/missions/{m}/events?limit=0", None, 422, "invalid_parameter",
     "query.limit: Input should be greater than or equal to 1"),
    ("GET", "/api/v1/missions/{m}/events?offset=-1", None, 422, "invalid_parameter",
     "query.offset: Input should be greater than or equal to 0"),
    ("GET", "/api/v1/missions/{m}/events?type=" + "x" * 65, None, 422, "invalid_parameter",
     "query.type: String should have at most 64 characters"),
    ("GET", "/api/v1/audit?limit=0", None, 422, "invalid_parameter",
     "query.limit: Input should be greater than or equal to 1"),
]  # fmt: skip


@pytest.mark.parametrize(("method", "path", "body", "status", "code", "detail"), EXACT_ERRORS,
                         ids=[f"{m} {p} {s}" for m, p, _, s, _, _ in EXACT_ERRORS])  # fmt: skip
def test_exact_error_details(
    station: Station, method: str, path: str, body: Any, status: int, code: str, detail: str
) -> None:
    m = _create(station)["id"]
    r = station.call(method, path.format(m=m), "admin", json=body)
    assert (r.status_code, r.json()) == (status, {"detail": detail.format(m=m), "code": code})


def test_aborting_twice_is_409_with_the_state_named(station: Station) -> None:
    m = _create(station)["id"]
    assert station.call("POST", f"/api/v1/missions/{m}/abort", "operator").status_code == 200
    r = station.call("POST", f"/api/v1/missions/{m}/abort", "operator")
    assert (r.status_code, r.json()) == (409, {
        "detail": f"cannot abort mission '{m}': it is aborted (needs draft or assigned or running)",
        "code": "invalid_state",
    })  # fmt: skip
