"""Security of a real ground station and agent (issue 13 §9), each over loopback only.

* every operation of ``/openapi.json`` but the public probes needs a valid token: none, a
  malformed header or an unknown token get 401 ``unauthorized`` with ``WWW-Authenticate: Bearer``,
  a body never read first (the per-role matrix of every route is tests/integration/api/
  test_api_auth.py; the WebSocket's, every role and a missing or revoked token, is
  tests/integration/system/test_ws_auth.py);
* CORS is closed by default: no ``Access-Control-Allow-*`` header for any origin, preflight or not;
* request bodies are bounded (server.api.gate.MAX_BODY_BYTES): over it, 413 ``too_large``, with a
  declared length or streamed, and an unauthenticated caller is refused before its body is read;
* an agent refuses a command that fails validation, and its vehicle is left as it was.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zenoh

from protocol import ENCODING, Command, CommandReply, Keys, UavState, decode, encode
from protocol.zenoh_config import build_config
from server.api.gate import MAX_BODY_BYTES
from tests.integration.system.conftest import ADMIN_TOKEN, System, wait_until

pytestmark = pytest.mark.timeout(180)

PUBLIC = {("get", "/healthz"), ("get", "/readyz"), ("get", "/metrics")}
"""The operations of the OpenAPI document that need no token (DESIGN §5)."""


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    system = System(Path(tmp_path_factory.mktemp("security")))
    system.serve()
    try:
        yield system
    finally:
        for name in reversed(list(system.procs)):
            system.stop(name)


def _operations(system: System) -> list[tuple[str, str, bool]]:
    doc = httpx.get(f"{system.base}/openapi.json", timeout=10).json()
    return [
        (method, path, bool(op.get("security")))
        for path, ops in doc["paths"].items()
        for method, op in ops.items()
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("authorization", "detail"),
    [
        (None, "missing Authorization header"),
        ("Basic dXNlcjpwYXNz", "malformed Authorization header"),
        ("Bearer skr_0000000000000000_not-a-real-secret", "invalid token"),
    ],
)
def test_every_operation_but_the_probes_needs_a_valid_token(
    served: System, authorization: str | None, detail: str
) -> None:
    operations = _operations(served)
    assert {(m, p) for m, p, secured in operations if not secured} == PUBLIC
    headers = {"content-type": "application/json", **({"Authorization": authorization} if authorization else {})}
    for method, path, secured in operations:
        if not secured:
            continue
        url = served.base + path.replace("{", "").replace("}", "")  # {mission_id} -> mission_id: a valid id
        r = httpx.request(method, url, headers=headers, content=b'{"broken": \xff', timeout=10)
        assert r.status_code == 401, (method, path, r.text)
        assert r.json()["code"] == "unauthorized" and r.json()["detail"].startswith(detail), (method, path, r.text)
        assert r.headers["www-authenticate"] == "Bearer", (method, path)


@pytest.mark.parametrize("method", ["GET", "POST", "OPTIONS"])
def test_cors_is_closed_by_default(served: System, method: str) -> None:
    headers = {
        "Origin": "http://evil.example",
        "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "authorization, content-type",
        "Authorization": f"Bearer {ADMIN_TOKEN}",
    }
    for path in ("/api/v1/missions", "/healthz", "/openapi.json"):
        r = httpx.request(method, served.base + path, headers=headers, timeout=10)
        assert not [h for h in r.headers if h.lower().startswith("access-control-")], (method, path, r.headers)
        assert r.status_code != 200 or method != "OPTIONS", (path, r.headers)


def test_request_bodies_are_bounded(served: System) -> None:
    big = b'{"name": "' + b"x" * (MAX_BODY_BYTES + 1) + b'"}'
    auth = {"Authorization": f"Bearer {ADMIN_TOKEN}", "content-type": "application/json"}
    r = httpx.post(f"{served.base}/api/v1/missions", content=big, headers=auth, timeout=60)
    assert (r.status_code, r.json()["code"]) == (413, "too_large"), r.text
    assert r.json()["detail"] == f"request body over {MAX_BODY_BYTES} bytes"

    def streamed() -> Iterator[bytes]:  # no Content-Length: chunked
        yield b'{"name": "'
        for _ in range(MAX_BODY_BYTES // (1 << 20) + 1):
            yield b"x" * (1 << 20)
        yield b'"}'

    r = httpx.post(f"{served.base}/api/v1/feasibility", content=streamed(), headers=auth, timeout=60)
    assert (r.status_code, r.json()["code"]) == (413, "too_large"), r.text
    r = httpx.post(
        f"{served.base}/api/v1/missions", content=big, headers={"content-type": "application/json"}, timeout=60
    )
    assert (r.status_code, r.json()["code"]) == (401, "unauthorized"), r.text
    spec = {"name": "n" * 200, "uavs": [{"id": f"uav-{i}", "position_m": [500.0 + i, 500.0]} for i in range(2000)]}
    r = httpx.post(f"{served.base}/api/v1/feasibility", json=spec, headers=auth, timeout=60)
    assert r.status_code == 200, r.text  # a large real spec (~130 kB) is well within the bound
    assert "unhandled error" not in served.log("server")


def test_an_agent_refuses_a_command_that_fails_validation(served: System, tmp_path: Path) -> None:
    spec_path = tmp_path / "spec.json"
    spec_path.write_text(json.dumps({"name": "sec", "uavs": [{"id": "uav-s1", "position_m": [500, 0]}]}))
    served.agents(spec_path, {"sec-host": ["uav-s1"]})
    keys = Keys("skyring")
    session = zenoh.open(build_config(mode="peer", connect=[served.router]))
    states: list[UavState] = []
    sub = session.declare_subscriber(
        keys.uav_state("uav-s1"), lambda s: states.append(decode(s.payload.to_bytes(), UavState))
    )
    try:
        assert wait_until(lambda: bool(states), 30), served.log("sec-host")

        def ask(payload: bytes) -> tuple[bool, str]:
            for reply in session.get(keys.uav_cmd("uav-s1"), payload=payload, encoding=ENCODING, timeout=10.0):
                if reply.ok is not None:
                    got = decode(reply.ok.payload.to_bytes(), CommandReply)
                    return got.ok, got.reason
                assert reply.err is not None
                return False, reply.err.payload.to_bytes().decode()
            raise AssertionError("no reply")

        hold = json.loads(encode(Command(op="hold", command_id="c-1", stamp_ns=time.time_ns(), t_s=0.0)))
        bad = [
            {**hold, "op": "self-destruct"},  # unknown op
            {**hold, "slot": 0},  # an assignment field on a non-assign op
            {**hold, "op": "assign", "mission_id": "m-1"},  # an assign without the rest
            {**hold, "stamp_ns": -1},  # out of range
            {**hold, "command_id": "bad id with spaces"},
        ]
        for body in bad:
            ok, reason = ask(json.dumps(body).encode())
            assert not ok and reason.startswith("malformed command: "), (body, reason)
        ok, reason = ask(b"\xff\xfe not json")
        assert not ok and reason.startswith("malformed command: "), reason
        ok, reason = ask(json.dumps({**hold, "mission_id": "m-not-mine"}).encode())  # decodes; not its mission
        assert not ok and reason, reason
        seen = len(states)
        assert wait_until(lambda: len(states) > seen + 2, 10)
        assert {s.mode for s in states[seen:]} == {"idle"}  # the vehicle is as it was
    finally:
        sub.undeclare()
        session.close()  # type: ignore[no-untyped-call]
        served.stop("sec-host")
    assert "Traceback" not in served.log("sec-host"), served.log("sec-host")
