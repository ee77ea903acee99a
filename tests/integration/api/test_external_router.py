"""With SKYRING_ZENOH_CONNECT the station joins an external router instead of embedding one (DESIGN §4)."""

from __future__ import annotations

import time
from pathlib import Path

import zenoh
from fastapi.testclient import TestClient

from protocol import ENCODING, Keys, UavState, encode
from protocol.zenoh_config import build_config, free_loopback_port, open_router
from server.app import create_app
from server.settings import load_settings
from tests.integration.api.conftest import ADMIN_TOKEN, wait_until


def test_the_station_hears_the_fleet_through_an_external_router(tmp_path: Path) -> None:
    port = free_loopback_port()
    router = open_router(port)  # stands in for zenohd
    endpoint = f"tcp/127.0.0.1:{port}"
    try:
        settings = load_settings(
            database_url=f"sqlite:///{tmp_path / 's.db'}", zenoh_connect=[endpoint], admin_token=ADMIN_TOKEN,
            fleet_admit_tokenless=True,  # the stand-in agent below declares no liveliness token
        )  # fmt: skip
        assert not settings.embedded_router
        with TestClient(create_app(settings)) as client:
            headers = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
            assert wait_until(lambda: client.get("/readyz").status_code == 200, 15)
            agent = zenoh.open(build_config(mode="peer", connect=[endpoint]))
            try:
                keys = Keys("skyring")

                def heard() -> bool:
                    st = UavState(
                        uav_id="uav-ext", seq=0, t_s=0.0, stamp_ns=time.time_ns(), x_m=1.0, y_m=2.0, z_m=100.0,
                        heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
                    )  # fmt: skip
                    agent.put(keys.uav_state("uav-ext"), encode(st), encoding=ENCODING)
                    return client.get("/api/v1/uavs/uav-ext", headers=headers).status_code == 200

                assert wait_until(heard, 15, 0.2)
                uav = client.get("/api/v1/uavs/uav-ext", headers=headers).json()
                assert uav["link"] == "active" and uav["last_state"]["x_m"] == 1.0
            finally:
                agent.close()  # type: ignore[no-untyped-call]
    finally:
        router.close()  # type: ignore[no-untyped-call]
