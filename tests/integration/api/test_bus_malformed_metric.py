"""``/metrics``' ``skyring_bus_malformed_total``: the target states, liveliness tokens and command
replies the station's bus refuses are counted where an operator can see them (docs/api.md,
Prometheus metrics; before it, the bus counted target states and tokens in memory only, no scrape
showed them, and replies not at all — found by tests/resilience/test_payload_fuzz.py)."""

from __future__ import annotations

from pathlib import Path

import zenoh
from fastapi.testclient import TestClient

from protocol import ENCODING, Command, CommandReply, Keys, TargetState, encode
from protocol.zenoh_config import build_config, free_loopback_port, has_match, open_router
from server.app import create_app
from server.bus.base import BusError
from server.bus.zenoh_bus import ZenohBus
from server.settings import load_settings
from tests.integration.api.conftest import ADMIN_TOKEN, wait_until
from tests.integration.api.test_router_link_api import _metric


def test_bad_target_states_and_tokens_are_counted_in_metrics(tmp_path: Path) -> None:
    port = free_loopback_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = load_settings(
        database_url=f"sqlite:///{tmp_path / 's.db'}", zenoh_connect=[endpoint], admin_token=ADMIN_TOKEN
    )
    keys = Keys()
    peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
    try:
        with TestClient(create_app(settings)) as client:
            assert wait_until(lambda: client.get("/readyz").status_code == 200, 15)
            assert _metric(client, "skyring_bus_malformed_total") == 0.0
            pub = peer.declare_publisher(keys.target_state("t-1"), encoding=ENCODING)
            assert wait_until(lambda: has_match(pub), 5)
            good = TargetState(target_id="t-2", seq=0, t_s=0.0, stamp_ns=1, x_m=0.0, y_m=0.0, vx_mps=0.0, vy_mps=0.0)
            pub.put(b"{not json")
            pub.put(encode(good))  # valid, but another target's id than its key's
            assert wait_until(lambda: _metric(client, "skyring_bus_malformed_total") == 2.0, 10)
            token = peer.liveliness().declare_token("skyring/alive/uav/Not_An_Id")
            assert wait_until(lambda: _metric(client, "skyring_bus_malformed_total") == 3.0, 10)
            token.undeclare()  # type: ignore[no-untyped-call]
            assert wait_until(lambda: _metric(client, "skyring_bus_malformed_total") == 4.0, 10)  # the DELETE too
            assert _metric(client, "skyring_telemetry_malformed_total") == 0.0  # no UAV state was bad
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        router.close()  # type: ignore[no-untyped-call]


def test_a_command_reply_that_does_not_decode_is_counted() -> None:
    port = free_loopback_port()
    keys = Keys()
    with open_router(port) as router, ZenohBus(router, keys) as bus:
        agent = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
        replies = iter([b"{not json", encode(_reply("someone-else")), encode(_reply("c-3"))])
        queryable = agent.declare_queryable(
            keys.uav_cmd("uav-1"), lambda q: q.reply(q.key_expr, next(replies), encoding=ENCODING)
        )
        try:
            assert wait_until(lambda: _answers(bus, "c-0"), 10)  # the queryable is reachable (first reply used)
            assert bus.malformed.count("skyring/uav/uav-1/cmd") == 1
            failed = bus.send_command("uav-1", _hold("c-2"), 5.0)  # decodes, but for another command
            assert isinstance(failed, BusError) and failed.reason.startswith("reply is for command"), failed
            assert bus.malformed.total == 1  # not malformed: a valid reply that does not fit
            ok = bus.send_command("uav-1", _hold("c-3"), 5.0)
            assert isinstance(ok, CommandReply) and ok.ok, ok
            assert bus.malformed.total == 1
        finally:
            queryable.undeclare()  # type: ignore[no-untyped-call]
            agent.close()  # type: ignore[no-untyped-call]


def _hold(command_id: str) -> Command:
    return Command(op="hold", command_id=command_id, stamp_ns=1, t_s=0.0)


def _reply(command_id: str) -> CommandReply:
    return CommandReply(command_id=command_id, uav_id="uav-1", ok=True, reason="", stamp_ns=1, t_s=0.0, mode="hold")


def _answers(bus: ZenohBus, command_id: str) -> bool:
    """One attempt got the (malformed) first reply: the queryable was matched."""
    result = bus.send_command("uav-1", _hold(command_id), 2.0)
    assert isinstance(result, BusError), result
    return result.reason.startswith("malformed reply: not JSON")
