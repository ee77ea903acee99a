"""protocol.bus_auth: issued files and their modes, the ACL a fleet gets, refused files, the
compose router's ACL, and the opt-out (docs/operations.md, bus security)."""

from __future__ import annotations

import argparse
import json
import stat
from pathlib import Path

import pytest
import zenoh

from protocol import Keys
from protocol.bus_auth import ANY_UAV, Identity, acl_for, issue, load_credentials
from protocol.zenoh_config import add_zenoh_arguments, build_config, bus_credentials_from_args

ROOT = Path(__file__).resolve().parents[3]
FLEET = [
    Identity("router", "router"),
    Identity("station", "station"),
    Identity("storage", "storage"),
    Identity("host-1", "agent", uav_ids=("uav-1", "uav-3"), host_id="host-1"),
    Identity("host-2", "agent", uav_ids=("uav-2",), host_id="host-2"),
    Identity("target", "target", target_ids=("target-1",)),
]


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_issue_writes_private_files_with_a_distinct_password_each(tmp_path: Path) -> None:
    files = issue(tmp_path / "bus", FLEET)
    assert _mode(tmp_path / "bus") == 0o700
    assert all(_mode(p) == 0o600 for p in (tmp_path / "bus").iterdir())
    creds = {u: load_credentials(p) for u, p in files.items()}
    passwords = [c.password for c in creds.values()]
    assert len(set(passwords)) == len(FLEET) and all(len(p) >= 32 for p in passwords)
    dictionary = (tmp_path / "bus" / "dictionary.txt").read_text().splitlines()
    assert sorted(dictionary) == sorted(f"{u}:{c.password}" for u, c in creds.items())
    assert creds["storage"].dictionary_file is None and creds["storage"].acl is None  # a client
    assert creds["host-1"].dictionary_file == tmp_path / "bus" / "dictionary.txt" and creds["host-1"].acl
    assert len({c.zid for c in creds.values()}) == len(FLEET)
    again = load_credentials(issue(tmp_path / "bus", FLEET)["host-1"])  # issuing again rotates
    assert again.password != creds["host-1"].password and again.zid != creds["host-1"].zid


def _allowed(acl: dict, user: str, message: str) -> set[str]:
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if f"user-{user}" in p["subjects"])
    return {
        k
        for rid in policy["rules"]
        if "ingress" in rules[rid]["flows"] and message in rules[rid]["messages"]
        for k in rules[rid]["key_exprs"]
    }


def test_the_acl_gives_each_role_only_its_own_keys() -> None:
    acl = acl_for(FLEET, keys=Keys(), zids={"router": "1234abcd"})
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert _allowed(acl, "host-1", "put") == {"skyring/uav/uav-1/state", "skyring/uav/uav-3/state"}
    assert _allowed(acl, "host-1", "reply") == {
        "skyring/uav/uav-1/cmd", "skyring/uav/uav-3/cmd", "skyring/agent/host-1/stats",
    }  # fmt: skip
    assert _allowed(acl, "host-1", "liveliness_token") == {"skyring/alive/uav/uav-1", "skyring/alive/uav/uav-3"}
    assert _allowed(acl, "host-1", "query") == set()  # hosts command no one
    assert _allowed(acl, "target", "put") == {"skyring/target/target-1/state"}
    assert _allowed(acl, "target", "declare_subscriber") == set()
    assert _allowed(acl, "station", "put") == {"skyring/gcs/events"}
    assert _allowed(acl, "station", "query") == {"skyring/uav/*/cmd", "skyring/agent/*/stats"}
    assert _allowed(acl, "storage", "declare_subscriber") == {"skyring/uav/*/state"}
    assert _allowed(acl, "storage", "put") == set()
    assert {"id": "zid-router", "zids": ["1234abcd"]} in acl["subjects"]
    with pytest.raises(ValueError, match="duplicate bus users"):
        acl_for([*FLEET, Identity("host-1", "target")], keys=Keys())


def test_zenoh_takes_the_issued_config(tmp_path: Path) -> None:
    files = issue(tmp_path / "bus", FLEET)
    config = build_config(mode="peer", credentials=files["host-1"])
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "host-1"
    assert json.loads(config.get_json("access_control/enabled")) is True
    assert json.loads(config.get_json("id")) == load_credentials(files["host-1"]).zid
    client = build_config(mode="client", connect=["tcp/127.0.0.1:7447"], credentials=files["host-1"], own_zid=False)
    assert json.loads(client.get_json("transport/auth/usrpwd/dictionary_file")) is None  # accepts no links
    assert json.loads(client.get_json("access_control/enabled")) is False
    assert json.loads(client.get_json("id")) != load_credentials(files["host-1"]).zid


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda p: p.chmod(0o644), "readable by others (mode 0644): chmod 600 it"),
        (lambda p: p.chmod(0o640), "readable by others (mode 0640)"),
        (lambda p: p.unlink(), "does not exist"),
        (lambda p: p.write_text("{not json"), "is not JSON"),
        (lambda p: p.write_text('{"user": "a"}'), "needs a non-empty 'user' and 'password'"),
        (lambda p: p.write_text('{"user": "a", "password": "b", "zid": "XYZ"}'), "'zid' must be"),
        (lambda p: (p.parent / "acl.json").chmod(0o644), "acl file"),
    ],
)
def test_a_bad_credentials_file_is_refused_in_one_line(tmp_path: Path, mutate, needle: str) -> None:  # type: ignore[no-untyped-def]
    path = issue(tmp_path / "bus", FLEET)["host-1"]
    password = load_credentials(path).password
    mutate(path)
    with pytest.raises(ValueError) as e:
        build_config(mode="peer", credentials=path)
    assert needle in str(e.value) and "\n" not in str(e.value) and password not in str(e.value)


def test_replicas_sharing_an_identity_get_no_zid_and_no_acl(tmp_path: Path) -> None:
    files = issue(tmp_path / "bus", [Identity("router", "router"), Identity("agent", "agent", uav_ids=(ANY_UAV,))])
    shared = load_credentials(files["agent"])
    assert shared.zid is None and shared.acl is None and shared.dictionary_file is not None
    acl = json.loads((tmp_path / "bus" / "acl.json").read_text())
    assert _allowed(acl, "agent", "put") == {"skyring/uav/*/state"}
    with pytest.raises(ValueError, match="uav id"):
        Identity("agent", "agent", uav_ids=("uav/1",))


def test_the_compose_router_acl_is_the_one_for_the_compose_identities() -> None:
    config = zenoh.Config.from_file(ROOT / "deploy" / "zenoh" / "router-auth.json5")
    committed = json.loads(config.get_json("access_control"))
    expected = acl_for(
        [
            Identity("station", "station"),
            Identity("storage", "storage"),
            Identity("target", "target", target_ids=("target-1",)),
            Identity("agent", "agent", uav_ids=(ANY_UAV,)),
        ],
        keys=Keys(),
    )
    for part in ("rules", "subjects", "policies"):
        assert [{k: v for k, v in x.items() if v} for x in committed[part]] == expected[part], part
    assert committed["default_permission"] == "deny" and committed["enabled"] is True
    assert json.loads(config.get_json("transport/auth/usrpwd/dictionary_file")) == "/run/skyring/bus/dictionary.txt"


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    return p.parse_args(list(argv))


def test_the_credentials_come_from_the_flag_the_environment_or_an_explicit_opt_out(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("SKYRING_ZENOH_AUTH", raising=False)
    monkeypatch.delenv("SKYRING_ZENOH_CREDENTIALS_FILE", raising=False)
    with pytest.raises(ValueError, match="no bus credentials: give --credentials FILE"):
        bus_credentials_from_args(_args(), who="agent")
    assert bus_credentials_from_args(_args("--credentials", "/x.json"), who="agent") == Path("/x.json")
    monkeypatch.setenv("SKYRING_ZENOH_CREDENTIALS_FILE", "/from-env.json")
    assert bus_credentials_from_args(_args(), who="agent") == Path("/from-env.json")
    assert capsys.readouterr().err == ""
    assert bus_credentials_from_args(_args("--insecure-bus"), who="agent") is None
    monkeypatch.setenv("SKYRING_ZENOH_AUTH", "False")
    assert bus_credentials_from_args(_args(), who="target") is None
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all("warning: the Zenoh bus is unauthenticated" in line for line in err)


def test_listeners_send_state_streams_toward_the_fleet_without_blocking(tmp_path: Path) -> None:
    """docs/wire.md §5: UAV and target states go toward agent hosts and targets with DROP (by their
    ZIDs), toward the station and storage with the publishers' BLOCK; clients get no overwrite."""
    files = issue(tmp_path / "bus", FLEET)
    zids = {u: load_credentials(p).zid for u, p in files.items()}
    assert _mode(tmp_path / "bus" / "qos.json") == 0o600
    router = build_config(mode="router", credentials=files["router"])
    (item,) = json.loads(router.get_json("qos/network"))
    assert item["zids"] == sorted([zids["host-1"], zids["host-2"], zids["target"]])
    assert not {zids["station"], zids["storage"], zids["router"]} & set(item["zids"])
    assert item["flows"] == ["egress"] and item["messages"] == ["put"]
    assert item["key_exprs"] == ["skyring/uav/*/state", "skyring/target/*/state"]
    assert item["overwrite"]["congestion_control"] == "drop"
    peer = build_config(mode="peer", credentials=files["host-1"])  # direct links to the other hosts too
    assert json.loads(peer.get_json("qos/network")) == [item]
    client = build_config(mode="client", connect=["tcp/127.0.0.1:7447"], credentials=files["host-1"])
    assert json.loads(client.get_json("qos/network")) in (None, [])


def test_a_config_files_own_overwrites_are_kept_and_its_own_item_of_that_id_wins(tmp_path: Path) -> None:
    files = issue(tmp_path / "bus", FLEET)
    own = [{"id": "mine", "messages": ["put"], "key_exprs": ["x/**"], "overwrite": {"priority": "data_low"}}]
    path = tmp_path / "router.json5"
    path.write_text(json.dumps({"mode": "router", "qos": {"network": own}}))
    ids = [
        x["id"] for x in json.loads(build_config(config_file=path, credentials=files["router"]).get_json("qos/network"))
    ]
    assert ids == ["mine", "states-toward-fleet"]
    own[0]["id"] = "states-toward-fleet"
    path.write_text(json.dumps({"mode": "router", "qos": {"network": own}}))
    (kept,) = json.loads(build_config(config_file=path, credentials=files["router"]).get_json("qos/network"))
    assert kept["key_exprs"] == ["x/**"]


def test_a_fleet_of_shared_identities_gets_no_overwrite(tmp_path: Path) -> None:
    files = issue(tmp_path / "bus", [Identity("router", "router"), Identity("agent", "agent", uav_ids=(ANY_UAV,))])
    assert json.loads((tmp_path / "bus" / "qos.json").read_text()) == {"network": []}
    assert json.loads(build_config(mode="router", credentials=files["router"]).get_json("qos/network")) in (None, [])


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("{not json", "is not JSON"),
        ('{"network": {}}', 'must hold {"network": [overwrite, ...]}'),
        ("[1]", "must hold"),
    ],
)
def test_a_bad_qos_file_is_refused_in_one_line(tmp_path: Path, content: str, needle: str) -> None:
    path = issue(tmp_path / "bus", FLEET)["router"]
    (tmp_path / "bus" / "qos.json").write_text(content)
    with pytest.raises(ValueError) as e:
        build_config(mode="router", credentials=path)
    assert needle in str(e.value) and "qos.json" in str(e.value) and "\n" not in str(e.value)
