"""Key expressions (protocol.keys, DESIGN §4, STYLE "Zenoh keys")."""

from __future__ import annotations

import dataclasses
import re

import pytest
import zenoh

from protocol.keys import DEFAULT_PREFIX, Keys, new_mission_id, validate_id, validate_prefix

K = Keys()


def test_default_prefix_and_concrete_keys() -> None:
    assert DEFAULT_PREFIX == "skyring"
    assert K.uav_state("uav-1") == "skyring/uav/uav-1/state"
    assert K.uav_cmd("uav-1") == "skyring/uav/uav-1/cmd"
    assert K.target_state("t-0") == "skyring/target/t-0/state"
    assert K.alive_uav("uav-1") == "skyring/alive/uav/uav-1"
    assert K.gcs_events == "skyring/gcs/events"
    assert K.agent_stats("host-a") == "skyring/agent/host-a/stats"


def test_wildcards() -> None:
    assert K.all_uav_states == "skyring/uav/*/state"
    assert K.all_alive_uavs == "skyring/alive/uav/*"
    assert K.all_target_states == "skyring/target/*/state"


def test_wildcards_match_the_concrete_keys_in_zenoh() -> None:
    # Zenoh's own key-expression algebra, not string comparison.
    assert zenoh.KeyExpr(K.all_uav_states).includes(zenoh.KeyExpr(K.uav_state("uav-42")))
    assert not zenoh.KeyExpr(K.all_uav_states).includes(zenoh.KeyExpr(K.uav_cmd("uav-42")))
    assert zenoh.KeyExpr(K.all_alive_uavs).includes(zenoh.KeyExpr(K.alive_uav("b-7")))
    assert not zenoh.KeyExpr(K.all_alive_uavs).intersects(zenoh.KeyExpr(K.uav_state("b-7")))


@pytest.mark.parametrize("uav_id", ["uav-1", "a", "0", "a-b-c", "z" * 63, "9lives"])
@pytest.mark.parametrize("prefix", ["skyring", "lab/skyring-2", "a/b/c"])
def test_round_trips(prefix: str, uav_id: str) -> None:
    k = Keys(prefix)
    assert k.parse_uav_state(k.uav_state(uav_id)) == uav_id
    assert k.parse_uav_cmd(k.uav_cmd(uav_id)) == uav_id
    assert k.parse_alive_uav(k.alive_uav(uav_id)) == uav_id
    assert k.parse_target_state(k.target_state(uav_id)) == uav_id


def test_parsers_accept_zenoh_key_expr() -> None:
    assert K.parse_uav_state(zenoh.KeyExpr("skyring/uav/uav-3/state")) == "uav-3"
    assert K.parse_alive_uav(zenoh.KeyExpr("skyring/alive/uav/uav-3")) == "uav-3"


@pytest.mark.parametrize(
    "key",
    [
        "other/uav/uav-1/state",  # other prefix
        "skyring2/uav/uav-1/state",  # prefix must be a whole chunk
        "skyring/uav/uav-1/cmd",  # other leaf
        "skyring/uav/uav-1/state/x",  # extra chunk
        "skyring/uav/a/b/state",  # id with '/'
        "skyring/uav//state",  # empty id
        "skyring/uav/state",
        "skyring/uav/UAV-1/state",  # invalid id
        "skyring/uav/*/state",  # wildcard is not an id
        "skyring/target/t-1/state",
        "",
    ],
)
def test_parse_uav_state_returns_none_for_other_keys(key: str) -> None:
    assert K.parse_uav_state(key) is None


@pytest.mark.parametrize(
    "key", ["skyring/alive/uav/", "skyring/alive/uav/a/b", "skyring/alive/uav/*", "skyring/alive/target/t-1"]
)
def test_parse_alive_returns_none_for_other_keys(key: str) -> None:
    assert K.parse_alive_uav(key) is None


def test_parse_with_custom_prefix_ignores_default_prefix() -> None:
    assert Keys("lab").parse_uav_state("skyring/uav/uav-1/state") is None
    assert Keys("lab").parse_uav_state("lab/uav/uav-1/state") == "uav-1"


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ("", "must not be empty"),
        ("UAV-1", "must be lowercase"),
        ("uav/1", "must not contain '/'"),
        ("uav*", "wildcards"),
        ("**", "wildcards"),
        ("uav$1", "wildcards"),
        ("-uav", "must start with a letter or a digit"),
        ("a" * 64, "64 characters long, at most 63"),
        ("uav_1", "contains '_'"),
        ("uav 1", "contains ' '"),
        ("uav-1\n", "contains '\\n'"),
        ("é", "contains 'é'"),
    ],
)
def test_validate_id_rejects_with_reason(bad: str, reason: str) -> None:
    with pytest.raises(ValueError, match="uav id") as info:
        validate_id(bad, what="uav id")
    assert reason in str(info.value)


def test_validate_id_rejects_non_str() -> None:
    with pytest.raises(ValueError, match="must be a str, got int"):
        validate_id(7)  # type: ignore[arg-type]


def test_builders_validate_ids() -> None:
    with pytest.raises(ValueError, match=r"uav id 'UAV-1' must be lowercase"):
        K.uav_state("UAV-1")
    with pytest.raises(ValueError, match=r"target id '\*' must not contain wildcards"):
        K.target_state("*")
    with pytest.raises(ValueError, match="must not contain '/'"):
        K.alive_uav("a/b")
    with pytest.raises(ValueError, match=r"host id 'Host_1' must be lowercase"):
        K.agent_stats("Host_1")


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ("", "must not be empty"),
        ("/skyring", "must not start or end with '/'"),
        ("skyring/", "must not start or end with '/'"),
        ("sky//ring", "empty chunk"),
        ("Skyring", "must be lowercase"),
        ("sky/**", "wildcards"),
        ("sky/*/x", "wildcards"),
        ("sky ring", "contains ' '"),
        ("a" * 201, "at most 200"),
    ],
)
def test_validate_prefix_rejects_with_reason(bad: str, reason: str) -> None:
    with pytest.raises(ValueError) as info:
        validate_prefix(bad)
    assert reason in str(info.value)
    with pytest.raises(ValueError):
        Keys(bad)


def test_keys_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        K.prefix = "other"  # type: ignore[misc]


def test_new_mission_id_follows_the_id_rule() -> None:
    ids = {new_mission_id() for _ in range(200)}
    assert len(ids) == 200
    assert all(re.fullmatch(r"m-[0-9a-f]{12}", i) and validate_id(i) == i for i in ids)
