"""Spoof injection through an authorised-but-lying source (issue 15, item 2), with real processes.

The paper's 4-UAV ring (preset ``paper-4uav-ring``) flies on two agent hosts at time scale 20. Once
it has converged, a test peer on uav-1's state key (a source that may publish there, and lies)
injects 50 states at (5000, 0), copying uav-1's latest seq and clock so only the position is
impossible. Expected: the station quarantines all 50 (``skyring_states_quarantined_total{kind="speed"}``,
none stored), raises exactly one ``implausible_state`` alert naming uav-1, its live metrics keep
the radius error small, and uav-1's ring neighbours ignore the lies (their hosts count them) and
keep their airspeed commands within the band they flew before the spoof. A UAV id heard only
through states (``intruder-1``, no liveliness token) is neither listed nor commandable.

The station stores in its own process here (``SKYRING_INGEST_PROCESS=false``) so that it sees every
sample: the storage worker's relay keeps only the newest state per UAV every 10 ms, which would
make the count of quarantined states depend on timing (the gate itself is the same either way).
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

import httpx
import pytest

from protocol import ENCODING, UavState, encode
from tests.integration.system.conftest import ADMIN_TOKEN, System, wait_until
from tests.resilience.fleet import Watcher

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

TIME_SCALE = 20.0
UAVS = ["uav-1", "uav-2", "uav-3", "uav-4"]
SPOOFS = 50
BAND_SLACK_MPS = 0.5
"""Neighbours' airspeed commands during the spoof stay within their pre-spoof band widened by this
(a neighbour that took the lie saturates its spacing term: +-5 m/s, CONTROL_SPEC §9)."""


class Peer(Watcher):
    """The test's Zenoh peer (:class:`tests.resilience.fleet.Watcher`: every UAV state, hosts' stats)
    that also lies on uav-1's key."""

    def latest(self, uav_id: str) -> UavState:
        with self.lock:
            return next(st for _, st in reversed(self.states) if st.uav_id == uav_id and st.x_m < 4000.0)

    def airspeeds(self, uav_id: str, t0: float, t1: float) -> list[float]:
        with self.lock:
            return [st.airspeed_mps for t, st in self.states if t0 <= t <= t1 and st.uav_id == uav_id]

    def put(self, st: UavState) -> None:
        self.session.put(f"skyring/uav/{st.uav_id}/state", encode(st), encoding=ENCODING)


def _quarantined(system: System) -> dict[str, float]:
    out = {}
    for line in httpx.get(system.base + "/metrics", timeout=5).text.splitlines():
        if line.startswith("skyring_states_quarantined_total{"):
            kind = line.split('kind="', 1)[1].split('"', 1)[0]
            out[kind] = float(line.rsplit(" ", 1)[1])
    return out


def _radius_error_m(system: System, mission_id: str) -> dict[str, float]:
    m = system.api("GET", f"/api/v1/missions/{mission_id}/metrics")
    return {u: abs(e) for u, e in m["radius_error_m"].items() if e is not None}


def test_a_lying_source_on_uav_1_is_quarantined_alerted_once_and_changes_nothing(
    system: System, ring_spec: Path
) -> None:
    system.serve({"SKYRING_INGEST_PROCESS": "false"})
    system.target()
    hosts = {"host-a": ["uav-1", "uav-2"], "host-b": ["uav-3", "uav-4"]}
    system.agents(ring_spec, hosts)

    def all_active() -> bool:
        fleet = {u["uav_id"]: u["link"] for u in system.api("GET", "/api/v1/uavs")["uavs"]}
        return all(fleet.get(u) == "active" for u in UAVS)

    assert wait_until(all_active, 60), system.all_logs()
    mission_id = system.api("POST", "/api/v1/missions", json.loads(ring_spec.read_text()))["id"]
    system.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": TIME_SCALE})
    peer = Peer(system.router)
    try:
        assert wait_until(lambda: any(e["type"] == "mission.converged" for e in system.events(mission_id)), 120, 0.5), (
            system.all_logs()
        )
        assert _quarantined(system) == {"speed": 0, "turn": 0, "seq_back": 0, "time_jump": 0, "unknown_uav": 0}
        readers = {  # uav-1's ring neighbours: the vehicles that read its state key
            u: host
            for host in hosts
            for u, v in peer.host_stats(host)["vehicles"].items()
            if "skyring/uav/uav-1/state" in v["subscriptions"]
        }
        assert len(readers) == 2, readers
        implausible = [peer.host_stats(host)["implausible"] for host in hosts]
        assert implausible == [{}] * len(hosts), implausible  # the genuine flight trips nothing

        pre0 = time.monotonic()
        pre_err = []
        while time.monotonic() < pre0 + 3.0:  # the pre-spoof band
            pre_err.append(max(_radius_error_m(system, mission_id).values()))
            time.sleep(0.1)
        pre1 = time.monotonic()
        during_err = []
        for _ in range(SPOOFS):  # 20 Hz for 2.5 s: uav-1's own seq and clock, an impossible place
            last = peer.latest("uav-1")
            peer.put(UavState(**{**{f: getattr(last, f) for f in last.__struct_fields__}, "seq": last.seq + 1,
                                 "stamp_ns": time.time_ns(), "x_m": 5000.0, "y_m": 0.0}))  # fmt: skip
            during_err.append(_radius_error_m(system, mission_id)["uav-1"])
            time.sleep(0.05)
        for _ in range(10):
            during_err.append(_radius_error_m(system, mission_id)["uav-1"])
            time.sleep(0.1)
        post1 = time.monotonic()

        # intruder-1: states, no liveliness token
        for k in range(20):
            peer.put(UavState(uav_id="intruder-1", seq=k, t_s=0.1 * k, stamp_ns=time.time_ns(), x_m=0.0, y_m=400.0,
                              z_m=120.0, heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0,
                              vy_mps=0.0, mode="idle"))  # fmt: skip
            time.sleep(0.05)

        assert wait_until(lambda: _quarantined(system).get("unknown_uav", 0) > 0, 10)
        q = _quarantined(system)
        print(f"quarantined: {q}; radius error pre max {max(pre_err):.3f} m, during max {max(during_err):.3f} m")
        assert q["speed"] == SPOOFS and q["turn"] == q["seq_back"] == q["time_jump"] == 0, q
        assert max(during_err) < max(1.0, 2 * max(pre_err)), (pre_err, during_err)

        alerts = [
            e for e in system.events(mission_id)
            if e["type"] == "alert.raised" and e["detail"]["kind"] == "implausible_state"
        ]  # fmt: skip
        assert len(alerts) == 1 and alerts[0]["detail"]["uav_ids"] == ["uav-1"], alerts
        assert alerts[0]["detail"]["quarantine_kind"] == "speed"

        for u in readers:
            pre = peer.airspeeds(u, pre0, pre1)
            during = peer.airspeeds(u, pre1, post1)
            lo, hi = min(pre) - BAND_SLACK_MPS, max(pre) + BAND_SLACK_MPS
            print(f"{u}: airspeed pre [{min(pre):.3f}, {max(pre):.3f}], during [{min(during):.3f}, {max(during):.3f}]")
            assert len(pre) > 100 and len(during) > 100
            assert lo <= min(during) and max(during) <= hi, (u, min(pre), max(pre), min(during), max(during))
        ignored = {host: peer.host_stats(host)["implausible"] for host in set(readers.values())}
        # each host judges a key once for all its readers (a subscriber's ring channel may drop some
        # samples when the host's loop is starved on a loaded machine, never adds any)
        assert all(SPOOFS // 2 <= n.get("speed", 0) <= SPOOFS for n in ignored.values()), ignored

        r = httpx.get(system.base + "/api/v1/uavs/intruder-1", timeout=5,
                      headers={"Authorization": f"Bearer {ADMIN_TOKEN}"})  # fmt: skip
        assert r.status_code == 404, r.text
        r = httpx.post(system.base + "/api/v1/uavs/intruder-1/commands", json={"op": "hold"}, timeout=10,
                       headers={"Authorization": f"Bearer {ADMIN_TOKEN}"})  # fmt: skip
        assert r.status_code == 404, r.text
        assert "intruder-1" not in {u["uav_id"] for u in system.api("GET", "/api/v1/uavs")["uavs"]}
    finally:
        peer.close()
    with sqlite3.connect(system.workdir / "skyring.db") as conn:
        (far,) = conn.execute("SELECT count(*) FROM telemetry WHERE x_m > 4000").fetchone()
    assert far == 0
