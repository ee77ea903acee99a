"""``SKYRING_PLAUSIBILITY_GATE`` (docs/plausibility.md, Cost): a real station (embedded storage worker,
separate Zenoh router) quarantines a state 5 km from its predecessor by default, and believes it with the
gate off, the switch bench/trust.py measures the gate's cost with."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest
import zenoh
from fastapi.testclient import TestClient

from protocol import ENCODING, Keys, UavState, encode
from protocol.zenoh_config import build_config, free_loopback_port, has_match, open_router
from server.app import create_app
from server.settings import load_settings
from tests.integration.api.conftest import ADMIN_TOKEN, wait_until

pytestmark = pytest.mark.timeout(120)
AUTH = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def _state(seq: int, x_m: float) -> bytes:
    return encode(UavState(
        uav_id="uav-g", seq=seq, t_s=0.1 * seq, stamp_ns=time.time_ns(), x_m=x_m, y_m=0.0, z_m=100.0,
        heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
    ))  # fmt: skip


def _quarantined_speed(client: TestClient) -> float:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith('skyring_states_quarantined_total{kind="speed"}'):
            return float(line.split()[1])
    raise AssertionError("skyring_states_quarantined_total{kind=speed} not in /metrics")


@pytest.mark.parametrize("gate", [True, False])
def test_an_impossible_jump_is_quarantined_unless_the_gate_is_off(
    tmp_path: Path, gate: bool, caplog: pytest.LogCaptureFixture
) -> None:
    port = free_loopback_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = load_settings(
        database_url=f"sqlite:///{tmp_path / 's.db'}", zenoh_connect=[endpoint], admin_token=ADMIN_TOKEN,
        plausibility_gate=gate,
    )  # fmt: skip
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        with TestClient(create_app(settings)) as client:
            assert wait_until(lambda: client.get("/readyz").status_code == 200, 30)
            assert ("plausibility gate is off" in caplog.text) is (not gate)
            token = peer.liveliness().declare_token(Keys().alive_uav("uav-g"))
            pub = peer.declare_publisher(Keys().uav_state("uav-g"), encoding=ENCODING)
            assert wait_until(lambda: has_match(pub), 10)
            for seq in range(10):
                pub.put(_state(seq, 2.0 * seq))
                time.sleep(0.1)

            def last_x() -> float | None:
                r = client.get("/api/v1/uavs/uav-g", headers=AUTH)
                st = r.json().get("last_state") if r.status_code == httpx.codes.OK else None
                return st["x_m"] if st else None

            assert wait_until(lambda: last_x() == 18.0, 10), last_x()
            pub.put(_state(10, 5000.0))
            if gate:
                assert wait_until(lambda: _quarantined_speed(client) == 1.0, 10)
                time.sleep(0.5)
                assert last_x() == 18.0  # never the UAV's current state
            else:
                assert wait_until(lambda: last_x() == 5000.0, 10), last_x()
                assert _quarantined_speed(client) == 0.0
            token.undeclare()  # type: ignore[no-untyped-call]
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        router.close()  # type: ignore[no-untyped-call]
