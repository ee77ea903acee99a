"""The API's last holes (issue 15): the caller judged before any body is decoded, a complete
``Allow`` on 405, audited callers, bounded audit rows of unauthenticated writes, strict numbers.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest

from server.api.audit import AnonymousAuditLimit
from tests.integration.api.conftest import Station

NOT_UTF8 = b'{"name": "\xff\xfe", "uavs": []}'
SPEC: dict[str, Any] = {
    "name": "holes",
    "uavs": [{"id": "uav-h1", "position_m": [500, 0]}, {"id": "uav-h2", "position_m": [-500, 0]}],
}


def _audit(station: Station) -> list[dict[str, Any]]:
    """The whole audit trail, oldest first (pages of 1000)."""
    rows: list[dict[str, Any]] = []
    while True:
        page = station.call("GET", f"/api/v1/audit?offset={len(rows)}&limit=1000", "admin").json()["events"]
        rows += page
        if len(page) < 1000:
            return rows


def _audit_count(station: Station) -> int:
    return len(_audit(station))


def _audit_since(station: Station, before: int) -> list[dict[str, Any]]:
    return _audit(station)[before:]


def _metric(station: Station, name: str) -> float:
    for line in station.client.get("/metrics").text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    raise AssertionError(f"{name} not in /metrics")


@pytest.mark.parametrize(
    ("role", "status", "code"),
    [(None, 401, "unauthorized"), ("viewer", 403, "forbidden"), ("operator", 422, "invalid_body")],
)
def test_a_body_that_is_not_utf8_is_judged_after_its_caller(
    station: Station, role: str | None, status: int, code: str
) -> None:
    before = _audit_count(station)
    r = station.client.post(
        "/api/v1/missions", content=NOT_UTF8, headers={**station.auth(role), "content-type": "application/json"}
    )
    assert (r.status_code, r.json()["code"]) == (status, code), r.text
    if status == 422:
        assert r.json()["detail"] == "body: not valid JSON (not UTF-8)"
    if status == 401:
        assert r.headers["www-authenticate"] == "Bearer"
    rows = _audit_since(station, before)
    assert [(e["actor"], e["result"]) for e in rows] == [
        ("anonymous" if role is None else f"test {role}", f"{status} {code}")
    ]


def test_a_bad_body_with_no_token_is_401_on_every_body_route(station: Station) -> None:
    """Not-JSON and wrongly-typed bodies too: the caller first, whatever the body."""
    for path in ("/api/v1/missions", "/api/v1/feasibility", "/api/v1/tokens", "/api/v1/missions/m-1/start"):
        for body in (NOT_UTF8, b"{not json", b'{"lead_s": false}'):
            r = station.client.post(path, content=body, headers={"content-type": "application/json"})
            assert r.status_code == 401, (path, body, r.text)


@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("PUT", "/api/v1/missions", "GET, POST"),
        ("DELETE", "/api/v1/missions", "GET, POST"),
        ("PUT", "/api/v1/tokens", "GET, POST"),
        ("PUT", "/api/v1/missions/m-1", "GET, DELETE"),
        ("PATCH", "/api/v1/missions/m-1/start", "POST"),
        ("POST", "/healthz", "GET"),
    ],
)
def test_405_names_every_method_of_the_path_and_is_audited_with_its_caller(
    station: Station, method: str, path: str, allow: str
) -> None:
    before = _audit_count(station)
    r = station.call(method, path, "viewer")
    assert (r.status_code, r.json()["code"]) == (405, "method_not_allowed"), r.text
    assert r.headers["allow"] == allow
    assert r.json()["detail"] == f"method {method} not allowed on {path}; allowed: {allow}"
    rows = _audit_since(station, before)
    assert [(e["actor"], e["result"], e["detail"]["role"]) for e in rows] == [
        ("test viewer", "405 method_not_allowed", "viewer")
    ]


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        ("/api/v1/missions/{m}/start", {"lead_s": False}, "body.lead_s"),
        ("/api/v1/missions/{m}/start", {"time_scale": True}, "body.time_scale"),
        ("/api/v1/missions", {**SPEC, "origin": {"alt_m": False}}, "body.origin.alt_m"),
        ("/api/v1/missions", {**SPEC, "standoff_radius_m": True}, "body.standoff_radius_m"),
        ("/api/v1/missions", {**SPEC, "standoff_radius_m": "300"}, "body.standoff_radius_m"),
        ("/api/v1/missions", {**SPEC, "wind_mps": [False, 0]}, "body.wind_mps.0"),
        ("/api/v1/missions", {**SPEC, "uavs": [{"id": "uav-h1", "position_m": [500, 0], "heading_rad": True}]},
         "body.uavs.0.heading_rad"),
    ],
)  # fmt: skip
def test_numbers_are_strict(station: Station, path: str, body: dict[str, Any], loc: str) -> None:
    mission = station.call("POST", "/api/v1/missions", "operator", json=SPEC).json()["id"]
    r = station.call("POST", path.format(m=mission), "operator", json=body)
    assert (r.status_code, r.json()["code"]) == (422, "invalid_body"), r.text
    assert r.json()["detail"].startswith(f"{loc}: Input should be a valid number"), r.text


def test_integers_are_still_floats(station: Station) -> None:
    r = station.call(
        "POST", "/api/v1/missions", "operator", json={**SPEC, "standoff_radius_m": 300, "wind_mps": [1, 0]}
    )
    assert r.status_code == 201, r.text
    assert r.json()["spec"]["standoff_radius_m"] == 300.0
    r = station.call(
        "POST", f"/api/v1/missions/{r.json()['id']}/start", "operator", json={"lead_s": 0, "time_scale": 2}
    )
    assert r.status_code != 422, r.text  # no UAV answers here: the start fails later, not for its body


def test_a_flood_of_unauthenticated_writes_adds_a_bounded_number_of_rows(station: Station) -> None:
    limit = station.client.app.state.audit_limit  # type: ignore[attr-defined]
    assert isinstance(limit, AnonymousAuditLimit)
    before = _audit_count(station)
    writes0 = _metric(station, "skyring_audit_unauthenticated_writes_total")
    suppressed0 = _metric(station, "skyring_audit_unauthenticated_suppressed_total")
    started = time.monotonic()
    statuses = {station.client.post("/api/v1/missions", json={}).status_code for _ in range(2000)}
    windows = int((time.monotonic() - started) // limit.window_s) + 2  # windows the flood can touch
    assert statuses == {401}
    rows = _audit_since(station, before)
    assert len(rows) <= limit.per_source * windows, len(rows)  # earlier tests may have used this window's rows
    assert all(e["actor"] == "anonymous" and e["result"] == "401 unauthorized" for e in rows)
    assert _metric(station, "skyring_audit_unauthenticated_writes_total") - writes0 == 2000
    suppressed = _metric(station, "skyring_audit_unauthenticated_suppressed_total") - suppressed0
    assert suppressed == 2000 - len(rows)
    # a caller with a token is always audited, flood or not
    station.call("POST", "/api/v1/missions", "viewer", json={})
    assert [e["actor"] for e in _audit_since(station, before + len(rows))] == ["test viewer"]


def test_every_metric_of_a_scrape_is_named_in_the_api_doc(station: Station) -> None:
    doc = (Path(__file__).resolve().parents[3] / "docs" / "api.md").read_text()
    section = doc[doc.index("### Prometheus metrics") : doc.index("## WebSocket")]
    named = set(re.findall(r"`(skyring_[a-z_]+)", section))
    prefix = "skyring_telemetry"
    named |= {prefix + short for short in re.findall(r"`(_[a-z_]+)`", section)}  # `_written_total` after the first
    scraped = {
        line.split()[2] for line in station.client.get("/metrics").text.splitlines() if line.startswith("# TYPE")
    }
    assert scraped - named == set(), sorted(scraped - named)
    assert {"skyring_audit_unauthenticated_writes_total", "skyring_audit_unauthenticated_suppressed_total"} <= scraped
