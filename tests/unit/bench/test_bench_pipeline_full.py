"""bench/pipeline.py's full mode: where the UAVs fly, the identities it issues on an authenticated bus,
and the neighbour states the hosts say they got."""

from __future__ import annotations

import json
from pathlib import Path
from types import ModuleType

from protocol.bus_auth import load_credentials


def test_full_mode_issues_each_host_its_own_uavs_an_observer_and_the_fleet_qos(
    pipeline: ModuleType, tmp_path: Path
) -> None:
    places = {"bench-host-1": ["m0-u0", "m0-u1"], "bench-host-2": ["m1-u0"]}
    files = pipeline.full_bus_files(tmp_path, places)
    assert set(files) == {"router", "storage", "station", *places}
    acl = json.loads((tmp_path / "bus" / "acl.json").read_text())
    for host, uavs in places.items():
        (rule,) = [r for r in acl["rules"] if r["id"] == f"{host}-state"]
        assert rule["key_exprs"] == sorted(f"skyring/uav/{u}/state" for u in uavs)
    # the observer asks the hosts for their stats: the station's rule
    (cmd,) = [r for r in acl["rules"] if r["id"] == "station-cmd"]
    assert "skyring/agent/*/stats" in cmd["key_exprs"]
    (item,) = load_credentials(files["router"]).qos_network or []
    assert item["zids"] == sorted(load_credentials(files[h]).zid for h in places)


def test_whole_missions_go_to_one_host_and_spread_ones_to_every_host(pipeline: ModuleType) -> None:
    specs = pipeline.fleet_specs(9, 3)  # 3 missions of 3
    whole = pipeline.placements(specs, 2)
    assert [sorted({u["id"].split("-")[0] for u in p}) for p in whole] == [["m0", "m2"], ["m1"]]
    spread = pipeline.placements(specs, 2, spread=True)
    assert [[u["id"] for u in p] for p in spread] == [
        ["m0-u0", "m0-u2", "m1-u0", "m1-u2", "m2-u0", "m2-u2"],
        ["m0-u1", "m1-u1", "m2-u1"],
    ]
    for p in (whole, spread):  # every UAV on exactly one host
        assert sorted(u["id"] for h in p for u in h) == sorted(u["id"] for s in specs for u in s["uavs"])


def test_neighbour_delivery_is_the_share_of_10_hz_each_vehicle_got_per_key(pipeline: ModuleType) -> None:
    def stats(a: int, b: int, degraded: bool = False) -> dict:
        return {"vehicles": {
            "m0-u0": {"degraded": False, "received": {"skyring/uav/m0-u1/state": a, "skyring/target/t0/state": 7}},
            "m0-u1": {"degraded": degraded, "received": {"skyring/uav/m0-u0/state": b}},
        }}  # fmt: skip

    got = pipeline.neighbour_delivery(stats(100, 50), stats(300, 200, degraded=True), 20.0)
    assert got == {"links": 2, "median": 1.0, "worst": 0.75, "degraded_at_end": 1}  # 200/20 s, 150/20 s
    assert pipeline.neighbour_delivery(None, stats(1, 1), 20.0) is None
