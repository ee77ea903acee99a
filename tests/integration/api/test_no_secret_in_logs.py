"""No secret in any log line (issue 14 item 2): a real ``skyring serve`` at its default log level, a
login of every kind, then every line the server and its storage worker wrote is searched.

Logins: HTTP ``Authorization: Bearer``, a script's ``?token=`` on an HTTP route (refused, but the
access log sees the URL), the WebSocket with the ``Authorization`` header, with ``?token=``, with
the subprotocols ``skyring.v1, bearer.<token>``, and with a one-use ``?ticket=``. The storage
worker's stderr is the server's (inherited); its stdout is the binary report pipe the station reads.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
from websockets.sync.client import connect

from protocol.zenoh_config import free_loopback_port
from server.logredact import REDACTED
from tests.waiting import wait_until

ADMIN = "skyring-log-test-admin-6f1c9e2a4b7d0c35"


def test_no_login_leaves_its_secret_in_a_log_line(tmp_path: Path) -> None:
    port, zport = free_loopback_port(), free_loopback_port()
    out, err = (tmp_path / "stdout.log").open("w+"), (tmp_path / "stderr.log").open("w+")
    env = {**os.environ, "SKYRING_DATABASE_URL": f"sqlite:///{tmp_path / 's.db'}", "SKYRING_ADMIN_TOKEN": ADMIN}
    proc = subprocess.Popen(
        [sys.executable, "-m", "skyring.cli", "serve", "--port", str(port), "--zenoh-listen", f"tcp/127.0.0.1:{zport}"],
        env=env, stdout=out, stderr=err, cwd=tmp_path,
    )  # fmt: skip
    base, ws_url = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/api/v1/ws"
    secrets = [ADMIN]
    try:
        with httpx.Client(base_url=base, timeout=10.0) as http:

            def ready() -> bool:
                try:
                    return http.get("/readyz").status_code == 200
                except httpx.HTTPError:
                    return False

            assert wait_until(ready, 60, 0.2), err.read()
            admin = {"Authorization": f"Bearer {ADMIN}"}
            r = http.post("/api/v1/tokens", json={"name": "log test", "role": "viewer"}, headers=admin)
            assert r.status_code == 201, r.text
            viewer = r.json()["token"]
            secrets.append(viewer)
            secrets.append(viewer.rsplit("_", 1)[1])  # the secret part alone
            assert http.get("/api/v1/whoami", headers={"Authorization": f"Bearer {viewer}"}).status_code == 200
            assert http.get(f"/api/v1/missions?token={viewer}").status_code == 401  # a script's mistake
            ticket = http.post("/api/v1/ws-tickets", headers=admin).json()["ticket"]
            secrets.append(ticket)
            logins = [
                {"uri": ws_url, "additional_headers": {"Authorization": f"Bearer {viewer}"}},
                {"uri": f"{ws_url}?token={viewer}"},
                {"uri": ws_url, "subprotocols": ["skyring.v1", f"bearer.{viewer}"]},
                {"uri": f"{ws_url}?ticket={ticket}"},
                {"uri": f"{ws_url}?token=not-{ADMIN}"},  # refused: 4401
            ]
            roles = []
            for kwargs in logins:
                with connect(**kwargs) as ws:  # type: ignore[arg-type]
                    first = json.loads(ws.recv(timeout=10))
                    roles.append(first.get("role") if first["op"] == "server_info" else first["op"])
            assert roles == ["viewer", "viewer", "viewer", "admin", "error"]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    time.sleep(0.2)
    out.seek(0)
    err.seek(0)
    logged = out.read() + err.read()
    assert "GET /api/v1/whoami" in logged and '"WebSocket /api/v1/ws' in logged  # access logs were on
    assert f"token={REDACTED}" in logged and f"ticket={REDACTED}" in logged  # and the URLs redacted
    for secret in secrets:
        leaks = [line for line in logged.splitlines() if secret in line]
        assert leaks == [], leaks
