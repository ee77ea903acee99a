"""WebSocket auth against a real ``skyring serve`` with real tokens: every role subscribes, a
revoked or missing token is refused with an error message and close code 4401."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.integration.system.conftest import System

pytestmark = pytest.mark.timeout(120)

SPEC: dict[str, Any] = {
    "name": "ws-auth",
    "architecture": "ring",
    "uavs": [{"id": "uav-w1", "position_m": [500, 0]}, {"id": "uav-w2", "position_m": [-500, 0]}],
}


def _refused(url: str, headers: dict[str, str] | None = None) -> tuple[dict[str, Any], int | None]:
    with connect(url, additional_headers=headers, open_timeout=10) as ws:
        msg = json.loads(ws.recv(timeout=5))
        try:
            ws.recv(timeout=5)
        except ConnectionClosed as e:
            return msg, e.rcvd.code if e.rcvd is not None else None
    raise AssertionError("the connection stayed open")


def test_every_role_subscribes_and_a_revoked_token_is_refused(system: System) -> None:
    system.serve()
    mission_id = system.api("POST", "/api/v1/missions", SPEC)["id"]
    url = f"ws://127.0.0.1:{system.http_port}/api/v1/ws"
    tokens = {role: system.api("POST", "/api/v1/tokens", {"name": f"ws {role}", "role": role}) for role in
              ("viewer", "operator", "admin")}  # fmt: skip
    for role, tok in tokens.items():
        via_query = role == "viewer"  # one through ?token=, the others through the header
        target = f"{url}?token={tok['token']}" if via_query else url
        headers = None if via_query else {"Authorization": f"Bearer {tok['token']}"}
        with connect(target, additional_headers=headers, open_timeout=10) as ws:
            hello = json.loads(ws.recv(timeout=5))
            assert hello["op"] == "server_info" and set(hello["capabilities"]["channels"]) == {
                "state",
                "events",
                "metrics",
            }
            ws.send(json.dumps({"op": "subscribe", "mission_id": mission_id, "channels": ["events"]}))
            ack = json.loads(ws.recv(timeout=5))
            assert (ack["op"], ack["mission_id"], ack["channels"]) == ("subscribed", mission_id, ["events"]), role
    viewer = tokens["viewer"]
    r = httpx.delete(
        f"{system.base}/api/v1/tokens/{viewer['id']}", headers={"Authorization": f"Bearer {tokens['admin']['token']}"}
    )
    assert r.status_code == 204
    msg, code = _refused(f"{url}?token={viewer['token']}")
    assert msg["op"] == "error" and msg["detail"].startswith("invalid token") and code == 4401
    msg, code = _refused(url)
    assert msg["op"] == "error" and msg["detail"].startswith("missing token") and code == 4401
