"""Auth matrix: every route × (no token, viewer, operator, admin) (issue "Ground station", Auth; DESIGN §5).

401 without a valid token (with ``WWW-Authenticate: Bearer``), 403 when the role is too low,
otherwise the route runs (whatever its own answer for the argument given). Health and
metrics are public. Every write is audited as an event with who, what and the result.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.routing import APIRoute, APIWebSocketRoute

from tests.integration.api.conftest import ScriptedFleet, Station, wait_until

ROLES = ("viewer", "operator", "admin")
RANK = {r: i for i, r in enumerate(ROLES)}

SPEC: dict[str, Any] = {
    "name": "auth-matrix",
    "architecture": "ring",
    "uavs": [
        {"id": "uav-a1", "position_m": [500, 0], "heading_rad": 0.0, "altitude_m": 120.0},
        {"id": "uav-a2", "position_m": [-500, 0], "heading_rad": 0.0, "altitude_m": 160.0},
    ],
}

# (method, path, json body, least role). {m} is a draft mission made per test, {u} a UAV id never heard,
# {p} a shipped preset.
ROUTES: list[tuple[str, str, Any, str]] = [
    ("GET", "/api/v1/missions", None, "viewer"),
    ("POST", "/api/v1/missions", SPEC, "operator"),
    ("GET", "/api/v1/missions/{m}", None, "viewer"),
    ("POST", "/api/v1/missions/{m}/start", {"time_scale": 1.0}, "operator"),
    ("POST", "/api/v1/missions/{m}/abort", None, "operator"),
    ("POST", "/api/v1/missions/{m}/complete", None, "operator"),
    ("POST", "/api/v1/missions/{m}/uavs", {"uav_id": "uav-zz"}, "operator"),
    ("POST", "/api/v1/missions/{m}/release-preview", {"uav_ids": ["uav-a1"]}, "viewer"),
    ("DELETE", "/api/v1/missions/{m}", None, "operator"),
    ("GET", "/api/v1/missions/{m}/graph", None, "viewer"),
    ("GET", "/api/v1/missions/{m}/telemetry", None, "viewer"),
    ("GET", "/api/v1/missions/{m}/telemetry.csv", None, "viewer"),
    ("GET", "/api/v1/missions/{m}/telemetry/span", None, "viewer"),
    ("GET", "/api/v1/missions/{m}/telemetry/frames", None, "viewer"),
    ("GET", "/api/v1/missions/{m}/metrics", None, "viewer"),
    ("GET", "/api/v1/missions/{m}/events", None, "viewer"),
    ("GET", "/api/v1/uavs", None, "viewer"),
    ("GET", "/api/v1/uavs/{u}", None, "viewer"),
    ("POST", "/api/v1/uavs/{u}/commands", {"op": "hold"}, "operator"),
    ("POST", "/api/v1/feasibility", SPEC, "viewer"),
    ("GET", "/api/v1/presets", None, "viewer"),
    ("GET", "/api/v1/presets/{p}", None, "viewer"),
    ("GET", "/api/v1/whoami", None, "viewer"),
    ("POST", "/api/v1/ws-tickets", None, "viewer"),
    ("GET", "/api/v1/tokens", None, "admin"),
    ("POST", "/api/v1/tokens", {"name": "matrix", "role": "viewer"}, "admin"),
    ("DELETE", "/api/v1/tokens/tok-unknown", None, "admin"),
    ("GET", "/api/v1/audit", None, "admin"),
]
PUBLIC = [
    ("GET", "/healthz"),
    ("GET", "/readyz"),
    ("GET", "/metrics"),
    ("GET", "/api/v1/healthz"),
    ("GET", "/api/v1/readyz"),
    ("GET", "/api/v1/metrics"),
    ("GET", "/"),  # the dashboard, or a redirect to /docs when none is built
]
NOT_API = {"/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"}  # FastAPI's own pages


def _draft(station: Station) -> str:
    r = station.call("POST", "/api/v1/missions", "operator", json=SPEC)
    assert r.status_code == 201, r.text
    mission_id: str = r.json()["id"]
    return mission_id


@pytest.mark.parametrize(("method", "path", "body", "least"), ROUTES, ids=[f"{m} {p}" for m, p, _, _ in ROUTES])
@pytest.mark.parametrize("role", [None, *ROLES], ids=["no-token", *ROLES])
def test_route_access(station: Station, method: str, path: str, body: Any, least: str, role: str | None) -> None:
    url = path.format(m=_draft(station), u="uav-never-heard", p="paper-4uav-ring")
    r = station.call(method, url, role, json=body)
    if role is None:
        assert r.status_code == 401, r.text
        assert r.json()["code"] == "unauthorized"
        assert r.headers.get("www-authenticate", "").lower().startswith("bearer")
    elif RANK[role] < RANK[least]:
        assert r.status_code == 403, r.text
        body_ = r.json()
        assert body_["code"] == "forbidden"
        assert role in body_["detail"] and least in body_["detail"]
    else:
        assert r.status_code not in (401, 403), r.text
        assert r.status_code < 500, r.text


def _served(routes: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Every route of the app with its full path (FastAPI keeps included routers as nodes)."""
    for route in routes:
        ctx = getattr(route, "include_context", None)
        if ctx is not None:
            yield from _served(ctx.included_router.routes, prefix + ctx.prefix)
        else:
            yield prefix + route.path, route


def test_the_matrix_covers_every_route_of_the_app(station: Station) -> None:
    """A route added to the app without a line in ROUTES or PUBLIC fails here."""
    tabled = {
        (m, p.replace("{m}", "{mission_id}").replace("{u}", "{uav_id}").replace("{p}", "{name}"))
        for m, p, _, _ in ROUTES
    }
    tabled = {(m, "/api/v1/tokens/{token_id}" if p.startswith("/api/v1/tokens/") else p) for m, p in tabled}
    tabled |= set(PUBLIC)
    served: set[tuple[str, str]] = set()
    for path, route in _served(station.client.app.routes):
        if isinstance(route, APIRoute):
            served |= {(m, path) for m in route.methods - {"HEAD"}}
        elif isinstance(route, APIWebSocketRoute):
            served.add(("WS", path))
        else:
            assert path in NOT_API or getattr(route, "name", None) == "dashboard", path
    assert served == tabled | {("WS", "/api/v1/ws")}  # the WebSocket's auth: tests below


@pytest.mark.parametrize(("method", "path", "body", "least"), [r for r in ROUTES if r[2] is not None])
@pytest.mark.parametrize("payload", [b"{not json", b"[1, 2]"], ids=["unparsable", "wrong-shape"])
@pytest.mark.parametrize("role", [None, *ROLES], ids=["no-token", *ROLES])
def test_a_bad_body_is_judged_after_the_caller(
    station: Station, method: str, path: str, body: Any, least: str, payload: bytes, role: str | None
) -> None:
    """FastAPI parses a body before any dependency runs: the caller must still get 401/403 first,
    and the audit must name who sent it."""
    url = path.format(m=_draft(station), u="uav-never-heard", p="paper-4uav-ring")
    headers = {**station.auth(role), "Content-Type": "application/json"}
    r = station.client.request(method, url, content=payload, headers=headers)
    want = 401 if role is None else 403 if RANK[role] < RANK[least] else 422
    assert r.status_code == want, r.text
    assert r.json()["code"] == {401: "unauthorized", 403: "forbidden", 422: "invalid_body"}[want]
    if want == 403:
        assert f"role {role} may not {method} {url}; needs {least}" == r.json()["detail"]


def test_a_bad_body_is_audited_with_its_sender(station: Station) -> None:
    mission_id = _draft(station)
    url = f"/api/v1/missions/{mission_id}/start"
    for role in ("viewer", "operator"):
        headers = {**station.auth(role), "Content-Type": "application/json"}
        station.client.post(url, content=b"{not json", headers=headers)
    events = station.call("GET", f"/api/v1/missions/{mission_id}/events?type=audit.", "viewer").json()["events"]
    got = [(e["actor"], e["detail"]["role"], e["result"]) for e in events if e["detail"]["route"].endswith("/start")]
    assert got == [("test viewer", "viewer", "403 forbidden"), ("test operator", "operator", "422 invalid_body")]


@pytest.mark.parametrize(("method", "path"), PUBLIC)
def test_health_and_metrics_are_public(station: Station, method: str, path: str) -> None:
    r = station.call(method, path, None)
    assert r.status_code == 200, r.text


@pytest.mark.parametrize(
    "header",
    ["Bearer", "Bearer not-a-token", "Basic dXNlcjpwYXNz", "bearer skyring-test-admin-0123456789abcdeX", "x"],
)
def test_bad_authorization_headers_are_401(station: Station, header: str) -> None:
    r = station.client.get("/api/v1/missions", headers={"Authorization": header})
    assert r.status_code == 401, r.text
    assert r.json()["code"] == "unauthorized"


def test_a_revoked_token_stops_working_at_once(station: Station) -> None:
    r = station.call("POST", "/api/v1/tokens", "admin", json={"name": "short-lived", "role": "operator"})
    assert r.status_code == 201
    token, token_id = r.json()["token"], r.json()["id"]
    ok = station.client.get("/api/v1/missions", headers={"Authorization": f"Bearer {token}"})
    assert ok.status_code == 200
    assert station.call("DELETE", f"/api/v1/tokens/{token_id}", "admin").status_code == 204
    gone = station.client.get("/api/v1/missions", headers={"Authorization": f"Bearer {token}"})
    assert gone.status_code == 401


def test_every_write_is_audited_with_who_what_and_result(station: Station) -> None:
    mission_id = _draft(station)
    refused = station.call("POST", f"/api/v1/missions/{mission_id}/abort", "viewer")
    assert refused.status_code == 403
    aborted = station.call("POST", f"/api/v1/missions/{mission_id}/abort", "operator")
    assert aborted.status_code == 200
    again = station.call("POST", f"/api/v1/missions/{mission_id}/abort", "operator")
    assert again.status_code == 409
    events = station.call("GET", f"/api/v1/missions/{mission_id}/events?type=audit.", "viewer").json()["events"]
    got = [(e["actor"], e["detail"]["route"], e["result"]) for e in events]
    assert got == [
        ("test operator", "/api/v1/missions", "ok"),
        ("test viewer", "/api/v1/missions/{mission_id}/abort", "403 forbidden"),
        ("test operator", "/api/v1/missions/{mission_id}/abort", "ok"),
        ("test operator", "/api/v1/missions/{mission_id}/abort", "409 invalid_state"),
    ]
    assert all(e["type"] == "audit.post" and e["stamp_ns"] > 0 for e in events)


def test_the_audit_trail_says_who_did_what_with_which_token(station: Station, fleet: ScriptedFleet) -> None:
    """Token management and commands (writes of no mission) are in GET /api/v1/audit, with the
    caller's token id, the command's op and the new token's id, name and role — never a secret."""
    before = station.call("GET", "/api/v1/audit?limit=10000", "admin").json()["count"]
    made = station.call("POST", "/api/v1/tokens", "admin", json={"name": "audited", "role": "operator"}).json()
    assert station.call("DELETE", f"/api/v1/tokens/{made['id']}", "admin").status_code == 204
    fleet.add("uav-au")
    assert wait_until(lambda: (fleet.publish("uav-au", 900.0, 0.0), station.call(
        "GET", "/api/v1/uavs/uav-au", "viewer").status_code == 200)[1], 10, 0.2)  # fmt: skip
    assert station.call("POST", "/api/v1/uavs/uav-au/commands", "operator", json={"op": "return"}).status_code == 200
    assert station.call("POST", "/api/v1/tokens", "operator", json={"name": "x", "role": "admin"}).status_code == 403
    page = station.call("GET", f"/api/v1/audit?offset={before}", "admin").json()
    got = [(e["actor"], e["type"], e["result"], e["mission_id"], e["detail"]) for e in page["events"]]
    tokens = {r["name"]: r["id"] for r in station.call("GET", "/api/v1/tokens", "admin").json()}
    admin_id = next(t["id"] for t in station.call("GET", "/api/v1/tokens", "admin").json() if t["role"] == "admin")
    assert [(a, t, r, m) for a, t, r, m, _ in got] == [
        ("SKYRING_ADMIN_TOKEN", "audit.post", "ok", None),
        ("SKYRING_ADMIN_TOKEN", "audit.delete", "ok", None),
        ("test operator", "audit.post", "ok", None),
        ("test operator", "audit.post", "403 forbidden", None),
    ]
    create, revoke, command, refused = (d for *_, d in got)
    assert create["actor_token_id"] == admin_id and create["role"] == "admin"
    assert (create["name"], create["new_role"], create["new_token_id"]) == ("audited", "operator", made["id"])
    assert made["token"] not in str(page)  # the secret is never audited
    assert revoke["token_id"] == made["id"] and revoke["route"] == "/api/v1/tokens/{token_id}"
    assert command["op"] == "return" and command["uav_id"] == "uav-au"
    assert command["actor_token_id"] == tokens["test operator"] and command["role"] == "operator"
    assert refused["actor_token_id"] == tokens["test operator"] and "new_token_id" not in refused
    assert page["count"] == len(page["events"]) == 4
