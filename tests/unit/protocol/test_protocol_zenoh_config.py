"""The Zenoh config helper (protocol.zenoh_config, DESIGN §4). No network here."""

from __future__ import annotations

import argparse
import json
import socket
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol.zenoh_config import (
    DEFAULT_ROUTER_ENDPOINT,
    LONE_ROUTER_SCOUTING_DELAY_MS,
    LOOPBACK_PEER_LISTEN,
    ROUTER_WAIT_BEFORE_CLOSE_US,
    SCOUTING_DELAY_KEY,
    TARGET_STATE_PRIORITY,
    WAIT_BEFORE_CLOSE_KEY,
    add_zenoh_arguments,
    build_config,
    config_from_args,
    free_loopback_port,
    open_router,
    validate_endpoint,
)


def _get(config: zenoh.Config, key: str) -> Any:
    return json.loads(config.get_json(key))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skyring-test")
    add_zenoh_arguments(parser)
    return parser


# --- argument parsing -----------------------------------------------------------------------
def test_argument_defaults() -> None:
    args = _parser().parse_args([])
    assert (args.mode, args.connect, args.listen, args.zenoh_config) == (None, [], [], None)


def test_arguments_repeatable(tmp_path: Path) -> None:
    args = _parser().parse_args(
        [
            "--mode", "client",
            "--connect", "tcp/127.0.0.1:7447",
            "--connect", "tls/router.example:7448",
            "--listen", "tcp/127.0.0.1:0",
            "--listen", "tcp/[::1]:7450",
            "--zenoh-config", str(tmp_path / "z.json5"),
        ]
    )  # fmt: skip
    assert args.mode == "client"
    assert args.connect == ["tcp/127.0.0.1:7447", "tls/router.example:7448"]
    assert args.listen == ["tcp/127.0.0.1:0", "tcp/[::1]:7450"]
    assert args.zenoh_config == tmp_path / "z.json5"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--connect", "localhost:7447"], "must look like proto/host:port"),
        (["--connect", "tcp/127.0.0.1:0"], "port 0 outside 1..65535"),
        (["--listen", "tcp/127.0.0.1:70000"], "port 70000 outside 0..65535"),
        (["--mode", "gateway"], "invalid choice: 'gateway'"),
    ],
)
def test_bad_arguments_exit_with_the_reason(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(argv)
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_config_from_args() -> None:
    args = _parser().parse_args(["--mode", "peer", "--connect", "tcp/127.0.0.1:7447", "--listen", "tcp/127.0.0.1:0"])
    config = config_from_args(args)
    assert _get(config, "mode") == "peer"
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(config, "scouting/multicast/enabled") is False


# --- endpoints ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/localhost:1",
        "udp/10.0.0.2:65535",
        "tls/router.example.org:7447",
        "quic/[::1]:7447",
        "ws/127.0.0.1:8080",
        "tcp/127.0.0.1:7447#iface=lo",
        "tls/host:7447?prio=1-7",
        "unixsock-stream//tmp/zenoh.sock",
    ],
)
def test_valid_endpoints(endpoint: str) -> None:
    assert validate_endpoint(endpoint) == endpoint


@pytest.mark.parametrize(
    ("endpoint", "message"),
    [
        ("", "must be a non-empty string"),
        ("foo", "must look like proto/host:port"),
        ("/127.0.0.1:7447", "must look like proto/host:port"),
        ("tcp/127.0.0.1", "must be tcp/host:port"),
        ("tcp/:7447", "must be tcp/host:port"),
        ("tcp/127.0.0.1:", "port '' is not a number"),
        ("tcp/127.0.0.1:http", "port 'http' is not a number"),
        ("tcp/127.0.0.1:-1", "port '-1' is not a number"),
        ("tcp/127.0.0.1:0", "port 0 outside 1..65535"),
        ("tcp/127.0.0.1:65536", "port 65536 outside 1..65535"),
        ("tcp/::1:7447", "IPv6 host must be written [addr]"),
        ("tcp/[::1:7447", "IPv6 host must be written [addr]"),
        ("tcp/127.0.0.1 :7447", "must not contain whitespace"),
        ("http/127.0.0.1:80", "unsupported protocol 'http'"),
        ("unixsock-stream/", "needs a socket path"),
    ],
)
def test_invalid_endpoints(endpoint: str, message: str) -> None:
    with pytest.raises(ValueError) as info:
        validate_endpoint(endpoint)
    assert message in str(info.value)


def test_listen_endpoint_may_use_port_zero() -> None:
    assert validate_endpoint("tcp/127.0.0.1:0", listen=True) == "tcp/127.0.0.1:0"


def test_endpoint_list_given_as_a_string_is_refused() -> None:
    with pytest.raises(ValueError, match="list of strings"):
        build_config(connect="tcp/127.0.0.1:7447")


# --- build_config ---------------------------------------------------------------------------
def test_defaults_peer_on_loopback_without_multicast() -> None:
    config = build_config()
    assert _get(config, "mode") == "peer"
    assert _get(config, "listen/endpoints") == [LOOPBACK_PEER_LISTEN]
    assert _get(config, "connect/endpoints") == []
    assert _get(config, "scouting/multicast/enabled") is False


def test_router_defaults_to_loopback_7447() -> None:
    config = build_config(mode="router")
    assert _get(config, "mode") == "router"
    assert _get(config, "listen/endpoints") == [DEFAULT_ROUTER_ENDPOINT] == ["tcp/127.0.0.1:7447"]


def test_a_router_waits_half_a_second_for_a_stuck_link_not_zenohs_five() -> None:
    """issue 13: a router forwards nothing else of a sender while it waits on one consumer (and a
    second sender's state of the same priority queued behind the first waits as long again)."""
    assert _get(zenoh.Config(), WAIT_BEFORE_CLOSE_KEY) == 5_000_000  # Zenoh 1.10's default, µs
    assert ROUTER_WAIT_BEFORE_CLOSE_US == 500_000
    assert _get(build_config(mode="router"), WAIT_BEFORE_CLOSE_KEY) == ROUTER_WAIT_BEFORE_CLOSE_US
    for mode in ("peer", "client"):  # their own publishers' queues: left as Zenoh has them
        assert _get(build_config(mode=mode, connect=["tcp/127.0.0.1:7447"]), WAIT_BEFORE_CLOSE_KEY) == 5_000_000


def test_a_router_config_file_may_set_its_own_wait_before_close(tmp_path: Path) -> None:
    path = _write(tmp_path, '{mode: "router", transport: {link: {tx: {queue: {congestion_control: '
                  "{block: {wait_before_close: 2000000}}}}}}}")  # fmt: skip
    assert _get(build_config(config_file=path), WAIT_BEFORE_CLOSE_KEY) == 2_000_000
    plain = _write(tmp_path, '{mode: "router"}', name="plain.json5")
    assert _get(build_config(config_file=plain), WAIT_BEFORE_CLOSE_KEY) == ROUTER_WAIT_BEFORE_CLOSE_US


def test_a_router_that_scouts_nothing_opens_without_zenohs_scouting_wait(tmp_path: Path) -> None:
    """issue 16 target 6: Zenoh's open sleeps its scouting delay (500 ms) even with multicast off."""
    assert _get(zenoh.Config(), SCOUTING_DELAY_KEY) is None  # Zenoh's built-in 500 ms applies
    assert LONE_ROUTER_SCOUTING_DELAY_MS == 0
    assert _get(build_config(mode="router"), SCOUTING_DELAY_KEY) == 0
    # anything to wait for keeps Zenoh's wait: routers to connect to, multicast scouting, peers
    assert _get(build_config(mode="router", connect=["tcp/127.0.0.1:7448"]), SCOUTING_DELAY_KEY) is None
    assert _get(build_config(mode="router", multicast_scouting=True), SCOUTING_DELAY_KEY) is None
    assert _get(build_config(mode="peer"), SCOUTING_DELAY_KEY) is None
    assert _get(build_config(mode="client", connect=["tcp/127.0.0.1:7447"]), SCOUTING_DELAY_KEY) is None
    path = _write(tmp_path, '{mode: "router", scouting: {delay: 250}}')  # a file's own value is kept
    assert _get(build_config(config_file=path), SCOUTING_DELAY_KEY) == 250


def test_a_router_opened_without_the_wait_takes_a_client_at_once() -> None:
    """Its listener is up when open returns: a client connecting right after is linked to it."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = zenoh.open(build_config(mode="router", listen=[endpoint], multicast_scouting=False))
    try:
        client = zenoh.open(build_config(mode="client", connect=[endpoint]))
        try:
            assert [str(z) for z in client.info.routers_zid()] == [str(router.info.zid())]
        finally:
            client.close()  # type: ignore[no-untyped-call]
    finally:
        router.close()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize("name", ["router.json5", "router-auth.json5", "router-tls.json5"])
def test_the_committed_router_configs_say_half_a_second_for_zenohd(name: str) -> None:
    """docker-compose runs the official zenohd with these files: they must carry the value themselves."""
    config = zenoh.Config.from_file(Path(__file__).resolve().parents[3] / "deploy" / "zenoh" / name)
    assert _get(config, WAIT_BEFORE_CLOSE_KEY) == ROUTER_WAIT_BEFORE_CLOSE_US


def test_target_states_have_a_priority_of_their_own() -> None:
    """A router queues each priority toward a consumer apart: target states waiting on a cut-off host
    must not share the UAV states' queue (Zenoh's default priority, which the agents' publishers keep)."""
    assert TARGET_STATE_PRIORITY == zenoh.Priority.DATA_HIGH
    uav_states: zenoh.Priority = zenoh.Priority.DEFAULT  # what the agents' state publishers leave it at
    assert uav_states != TARGET_STATE_PRIORITY


def test_client_gets_no_listen_endpoints_inserted() -> None:
    config = build_config(mode="client", connect=["tcp/127.0.0.1:7447"])
    assert _get(config, "mode") == "client"
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(config, "listen/endpoints") == _get(zenoh.Config(), "listen/endpoints")  # untouched


def test_explicit_values() -> None:
    config = build_config(
        mode="peer", connect=["tcp/127.0.0.1:7447", "tcp/127.0.0.2:7447"], listen=["tcp/127.0.0.1:7500"],
        multicast_scouting=True,
    )  # fmt: skip
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/127.0.0.2:7447"]
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:7500"]
    assert _get(config, "scouting/multicast/enabled") is True


def test_bad_mode_and_endpoints_raise() -> None:
    with pytest.raises(ValueError, match="mode 'gateway' is not one of peer, client, router"):
        build_config(mode="gateway")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"port 99999 outside 1\.\.65535"):
        build_config(connect=["tcp/127.0.0.1:99999"])


# --- config files ---------------------------------------------------------------------------
def test_missing_config_file_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.json5"
    with pytest.raises(ValueError, match=rf"Zenoh config file '{path}' does not exist"):
        build_config(config_file=path)


@pytest.mark.parametrize(
    ("name", "text", "detail"),
    [
        ("broken.json5", '{mode: "peer",', "cannot be used"),
        ("unknown.json5", "{bogus: 1}", "unknown field `bogus`"),
        ("badmode.json5", '{mode: "gateway"}', "cannot be used"),
        ("noext", '{mode: "peer"}', "extension"),
    ],
)
def test_unparsable_config_file_names_the_file(tmp_path: Path, name: str, text: str, detail: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        build_config(config_file=path)
    assert f"Zenoh config file '{path}'" in str(info.value)
    assert detail in str(info.value)


def test_directory_is_not_a_config_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist or is not a file"):
        build_config(config_file=tmp_path)


def _write(tmp_path: Path, text: str, name: str = "zenoh.json5") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_config_file_values_are_kept_and_flags_override(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        """{
          // JSON5: comments and unquoted keys
          mode: "client",
          connect: { endpoints: ["tcp/10.1.2.3:7447"] },
          transport: { unicast: { max_links: 2 } },
        }""",
    )
    from_file = build_config(config_file=path)
    assert _get(from_file, "mode") == "client"
    assert _get(from_file, "connect/endpoints") == ["tcp/10.1.2.3:7447"]
    assert _get(from_file, "transport/unicast/max_links") == 2
    assert _get(from_file, "scouting/multicast/enabled") is False  # off unless the file says so

    overridden = build_config(config_file=str(path), mode="peer", connect=["tcp/127.0.0.1:7447"])
    assert _get(overridden, "mode") == "peer"
    assert _get(overridden, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(overridden, "transport/unicast/max_links") == 2


def test_multicast_enabled_by_file_is_kept_unless_forced_off(tmp_path: Path) -> None:
    path = _write(tmp_path, "{scouting: {multicast: {enabled: true}}}")
    assert _get(build_config(config_file=path), "scouting/multicast/enabled") is True
    assert _get(build_config(config_file=path, multicast_scouting=False), "scouting/multicast/enabled") is False


def test_config_from_args_reads_the_file(tmp_path: Path) -> None:
    path = _write(tmp_path, '{mode: "router", listen: {endpoints: ["tcp/127.0.0.1:17447"]}}')
    config = config_from_args(_parser().parse_args(["--zenoh-config", str(path)]))
    assert _get(config, "mode") == "router"
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:17447"]


# --- helpers --------------------------------------------------------------------------------
def test_free_loopback_port_is_bindable() -> None:
    port = free_loopback_port()
    assert 1 <= port <= 65535
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))


@pytest.mark.parametrize("port", [0, 65536, -1, True, 7447.0])
def test_open_router_rejects_bad_ports(port: Any) -> None:
    with pytest.raises(ValueError, match=r"port must be an int in 1\.\.65535"):
        open_router(port)


def test_endpoint_address_splits_host_endpoints() -> None:
    from protocol.zenoh_config import endpoint_address

    assert endpoint_address("tcp/127.0.0.1:7447") == ("tcp", "127.0.0.1", 7447)
    assert endpoint_address("tcp/[::1]:0?iface=lo#x") == ("tcp", "::1", 0)
    assert endpoint_address("unixsock-stream/tmp/z.sock") is None
    with pytest.raises(ValueError, match="port"):
        endpoint_address("tcp/host:http")
