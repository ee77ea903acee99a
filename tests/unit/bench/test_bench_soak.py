"""bench/soak.py's flags: fault names are checked, and only a network fault (``partition``,
``loss``) needs network namespaces, refused with the reason where they cannot be made; the bus
credentials it issues."""

from __future__ import annotations

import json
from pathlib import Path
from types import ModuleType, SimpleNamespace

import pytest


def no_namespaces() -> str:
    return "not root (network namespaces, veth and nft need CAP_NET_ADMIN)"


def namespaces_not_asked() -> str:
    raise AssertionError("netns_unavailable() called for a run without a network fault")


def test_unknown_fault_names_are_refused(soak: ModuleType, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        soak.parse_args(["--faults", "agent_stop,flood,partition"])
    assert exit_.value.code == 2
    assert "unknown fault(s) flood; choose from agent_kill," in capsys.readouterr().err


def test_a_fault_list_naming_no_fault_is_refused(soak: ModuleType, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        soak.parse_args(["--faults", " , "])
    assert exit_.value.code == 2
    assert "--faults names no fault" in capsys.readouterr().err


@pytest.mark.parametrize("faults", ["partition", "agent_stop,loss", ",".join(["partition", "loss"])])
def test_a_network_fault_without_namespaces_is_refused_with_the_reason(
    soak: ModuleType, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], faults: str
) -> None:
    monkeypatch.setattr(soak, "netns_unavailable", no_namespaces)
    with pytest.raises(SystemExit) as exit_:
        soak.parse_args(["--faults", faults, "--uavs", "40"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1, err  # one line, no usage
    named = ", ".join(f for f in soak.NET_FAULTS if f in faults.split(","))
    assert err[0].endswith(f"--faults {named} needs network namespaces, unavailable here: {no_namespaces()}")


def test_a_network_fault_with_namespaces_is_accepted(soak: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(soak, "netns_unavailable", lambda: None)
    args = soak.parse_args(["--faults", "partition,loss,agent_kill", "--uavs", "40"])
    assert args.faults == ["partition", "loss", "agent_kill"] and args.netns is True


def test_the_default_is_every_fault_so_it_needs_namespaces(soak: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(soak, "netns_unavailable", lambda: None)
    args = soak.parse_args([])
    assert args.faults == list(soak.FAULTS) and set(soak.NET_FAULTS) <= set(args.faults) and args.netns is True


def test_without_a_network_fault_namespaces_are_not_asked(soak: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(soak, "netns_unavailable", namespaces_not_asked)
    args = soak.parse_args(["--faults", "agent_kill, agent_stop,server_kill,router_restart,pg_restart"])
    assert args.faults == ["agent_kill", "agent_stop", "server_kill", "router_restart", "pg_restart"]
    assert args.netns is False


def test_a_network_fault_needs_a_deployment_with_namespaces(soak: ModuleType) -> None:
    plain = SimpleNamespace(host_ids=["soak-host-1", "soak-host-2"], net={})  # a Deployment without netns
    with pytest.raises(ValueError, match="needs the agent hosts in namespaces"):
        soak.Fault("partition", plain)
    with pytest.raises(ValueError, match="unknown fault 'flood'"):
        soak.Fault("flood", plain)
    assert soak.Fault("agent_stop", plain).victim == "soak-host-2"


def test_the_writer_drops_of_a_fault_are_a_difference_and_none_across_a_restart(soak: ModuleType) -> None:
    before = {"dropped_total": 100.0, "written_total": 5000.0, "queue_depth": 0.0}
    assert soak.writer_dropped(before, {"dropped_total": 350.0, "written_total": 9000.0}) == 250
    assert soak.writer_dropped(before, {"dropped_total": 100.0, "written_total": 800.0}) is None  # restarted
    assert soak.writer_dropped({}, {"dropped_total": 20.0, "written_total": 1.0}) is None
    assert soak.writer_dropped(before, {}) is None  # the station did not answer


def test_the_soak_issues_each_host_its_own_uavs_and_the_listeners_the_fleet_qos(
    soak: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The soak runs authenticated unless told otherwise: an identity per process, each host owning
    the UAVs of its placement, so the router sends states toward the hosts with DROP (docs/wire.md §5)."""
    from protocol.bus_auth import load_credentials

    monkeypatch.setattr(soak, "netns_unavailable", lambda: None)
    assert soak.parse_args([]).insecure_bus is False and soak.parse_args(["--insecure-bus"]).insecure_bus is True
    dep = soak.Deployment(tmp_path, pg=None, hosts=2)
    try:
        specs = soak.fleet_specs(10, 5)
        soak.place_specs(dep, specs)
        dep.issue_bus()
        acl = json.loads((tmp_path / "bus" / "acl.json").read_text())
        owned: list[str] = []
        for host in dep.host_ids:
            mine = [u["id"] for u in json.loads((tmp_path / f"{host}.json").read_text())["uavs"]]
            (rule,) = [r for r in acl["rules"] if r["id"] == f"{host}-state"]
            assert rule["key_exprs"] == sorted(f"skyring/uav/{u}/state" for u in mine)
            assert dep._bus_args(host) == ["--credentials", str(dep.bus[host])]
            owned += mine
        assert sorted(owned) == sorted(u["id"] for s in specs for u in s["uavs"])  # each UAV, one host
        (item,) = load_credentials(dep.bus["router"]).qos_network or []
        assert item["zids"] == sorted(load_credentials(dep.bus[h]).zid for h in dep.host_ids)
        open_bus = soak.Deployment(tmp_path / "open", pg=None, hosts=2, bus_auth=False)
        open_bus.issue_bus()
        assert open_bus._bus_args("router") == ["--insecure-bus"] and not (tmp_path / "open" / "bus").exists()
    finally:
        dep.client.close()
