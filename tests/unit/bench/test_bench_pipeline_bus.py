"""bench/pipeline.py's full mode on an authenticated bus: the identities it issues."""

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
