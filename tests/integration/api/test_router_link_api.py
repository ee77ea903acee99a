"""``/readyz``'s ``router`` check and ``/metrics``' router gauges for a station that is a client of a
separate router (server.bus.router_link, issue 13): the router closed makes the station not ready
(503, the check says for how long), the gauge 0 and one loss counted; reopened on the same port,
the station rejoins it (its reconnect policy) and is ready again."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from protocol.zenoh_config import free_loopback_port, open_router
from server.app import create_app
from server.settings import load_settings
from tests.integration.api.conftest import ADMIN_TOKEN, wait_until


def _metric(client: TestClient, name: str) -> float:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    raise AssertionError(f"{name} not in /metrics")


def test_readyz_and_metrics_follow_the_router_link(tmp_path: Path) -> None:
    port = free_loopback_port()
    router = open_router(port)
    settings = load_settings(
        database_url=f"sqlite:///{tmp_path / 's.db'}", zenoh_connect=[f"tcp/127.0.0.1:{port}"], admin_token=ADMIN_TOKEN
    )
    try:
        with TestClient(create_app(settings)) as client:
            assert wait_until(lambda: client.get("/readyz").status_code == 200, 15)
            assert client.get("/readyz").json()["checks"]["router"] == "ok"
            assert _metric(client, "skyring_zenoh_router_linked") == 1.0
            assert _metric(client, "skyring_zenoh_router_losses_total") == 0.0

            router.close()  # type: ignore[no-untyped-call]
            assert wait_until(lambda: client.get("/readyz").status_code == 503, 10)
            ready = client.get("/readyz").json()
            assert ready["ready"] is False and ready["checks"]["router"].startswith("no router for ")
            assert ready["checks"]["zenoh"] == "ok"  # the session is open: only its router is gone
            assert _metric(client, "skyring_zenoh_router_linked") == 0.0
            assert _metric(client, "skyring_zenoh_router_losses_total") == 1.0

            router = open_router(port)
            assert wait_until(lambda: client.get("/readyz").status_code == 200, 20)
            assert client.get("/readyz").json()["checks"]["router"] == "ok"
            assert _metric(client, "skyring_zenoh_router_linked") == 1.0
            assert _metric(client, "skyring_zenoh_router_losses_total") == 1.0
    finally:
        router.close()  # type: ignore[no-untyped-call]
