"""End to end with real processes (issue "Ground station", Tests): server, target and agent hosts on loopback.

The paper's 4-UAV ring (seed §V.A, preset ``paper-4uav-ring``) at time scale 20, created and
started over HTTP. Offline reference (``skyring sim``, CONTROL_SPEC §12): spacing settles at
256.75 s of mission time; the live monitor's ``mission.converged`` must say the same.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest
from websockets.sync.client import connect

from protocol.presets import load_preset
from tests.integration.system.conftest import ADMIN_TOKEN, System, storage_worker_pid, wait_until

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

TIME_SCALE = 20.0
SPACING_SETTLE_S = 256.75
"""Offline reference of paper-4uav-ring (skyring sim, dt 0.05)."""
UAVS = ["uav-1", "uav-2", "uav-3", "uav-4"]
RECOVERY_MARGIN_S = 30.0
"""A restarted server runs its missions again within this (wall s): a margin that holds on a loaded
2-core machine, where the API alone has taken 8 s to answer after a respawn. Tight figures are printed."""


def _start_mission(system: System, spec_path: Path, hosts: dict[str, list[str]]) -> str:
    system.serve()
    system.target()
    system.agents(spec_path, hosts)

    def all_active() -> bool:
        fleet = {u["uav_id"]: u["link"] for u in system.api("GET", "/api/v1/uavs")["uavs"]}
        return all(fleet.get(u) == "active" for u in UAVS)

    assert wait_until(all_active, 60), system.all_logs()
    spec = json.loads(spec_path.read_text())
    mission_id: str = system.api("POST", "/api/v1/missions", spec)["id"]
    return mission_id


def _converged(system: System, mission_id: str, n_uavs: int) -> dict[str, Any] | None:
    for e in system.events(mission_id):
        if e["type"] == "mission.converged" and e["detail"]["n_uavs"] == n_uavs:
            return e
    return None


def _ws_frames(system: System, mission_id: str, seconds: float) -> list[dict[str, Any]]:
    frames = []
    url = f"ws://127.0.0.1:{system.http_port}/api/v1/ws?token={ADMIN_TOKEN}"
    with connect(url, open_timeout=10) as ws:
        frames.append(json.loads(ws.recv(timeout=5)))
        ws.send(json.dumps({"op": "subscribe", "mission_id": mission_id, "channels": ["state", "events", "metrics"],
                            "max_rate_hz": 10}))  # fmt: skip
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                frames.append(json.loads(ws.recv(timeout=max(0.01, end - time.monotonic()))))
            except TimeoutError:
                break
    return frames


def test_a_mission_over_http_converges_every_sample_is_stored_and_websocket_clients_see_it(
    system: System, ring_spec: Path
) -> None:
    mission_id = _start_mission(system, ring_spec, {"host-a": ["uav-1", "uav-2"], "host-b": ["uav-3", "uav-4"]})
    started = system.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": TIME_SCALE})
    assert started["mission"]["state"] == "running"

    frames = _ws_frames(system, mission_id, 3.0)
    assert frames[0]["op"] == "server_info" and "version" in frames[0] and "capabilities" in frames[0]
    states = [f for f in frames if f["op"] == "state"]
    assert 10 <= len(states) <= 32, [f["op"] for f in frames]  # ~10 frames/s for 3 s
    sample = states[-1]["samples"][0]
    assert {"uav_id", "t_s", "x_m", "y_m", "heading_rad", "airspeed_mps", "seq"} <= set(sample)
    assert {s["uav_id"] for f in states for s in f["samples"]} == set(UAVS)
    assert any(f["op"] == "metrics" and f["mission_id"] == mission_id for f in frames)

    assert wait_until(lambda: _converged(system, mission_id, 4) is not None, 120, 0.5), system.all_logs()
    ev = _converged(system, mission_id, 4)
    assert ev is not None
    print(f"converged at t = {ev['detail']['t_s']:.2f} s (offline {SPACING_SETTLE_S} s)")
    assert abs(ev["detail"]["t_s"] - SPACING_SETTLE_S) < 5.0, ev
    assert ev["detail"]["radius_error_max_m"] < 1.0 and ev["detail"]["spacing_error_max_deg"] < 1.0

    # the stored telemetry shows it: every UAV on the circle after the convergence time
    t_conv = ev["detail"]["t_s"]
    tel = system.api("GET", f"/api/v1/missions/{mission_id}/telemetry?since_s={t_conv}&max_points=50")
    assert {s["uav_id"] for s in tel["samples"]} == set(UAVS)
    assert max(abs(s["range_m"] - 300.0) for s in tel["samples"]) < 1.0

    # every sample the agents sent is stored (count by seq)
    published = 0
    for host in ("host-a", "host-b"):
        assert system.stop(host) == 0
        published += json.loads(system.log(host).strip().splitlines()[-1])["published"]

    def flushed() -> bool:
        m = {line.split()[0]: float(line.split()[1]) for line in _metrics(system) if line and line[0] != "#"}
        return m["skyring_telemetry_written_total"] >= published and m["skyring_telemetry_dropped_total"] == 0

    assert wait_until(flushed, 20)
    with sqlite3.connect(system.workdir / "skyring.db") as db:
        rows = dict(db.execute("SELECT uav_id, COUNT(*) FROM telemetry GROUP BY uav_id").fetchall())
        cover = {
            u: db.execute(
                "SELECT MIN(seq), MAX(seq), COUNT(DISTINCT seq) FROM telemetry WHERE uav_id = ?", (u,)
            ).fetchone()
            for u in UAVS
        }
    assert sum(rows[u] for u in UAVS) == published
    for u, (lo, hi, distinct) in cover.items():
        assert lo == 0 and distinct == hi + 1 == rows[u], (u, lo, hi, distinct, rows[u])


def _metrics(system: System) -> list[str]:
    import httpx

    return httpx.get(system.base + "/metrics", timeout=5).text.splitlines()


@pytest.mark.parametrize(
    ("preset", "killed", "spacing_deg"),
    [
        ("paper-4uav-ring", ["uav-4"], 120.0),
        ("paper-4uav-chain", ["uav-4"], 120.0),
        ("paper-4uav-ring", ["uav-3", "uav-4"], 180.0),  # a host with two UAVs: both lost
    ],
    ids=["ring", "chain", "ring-two-lost"],
)
def test_a_killed_agent_host_is_lost_within_3_s_and_the_survivors_reconverge(
    system: System, tmp_path: Path, preset: str, killed: list[str], spacing_deg: float
) -> None:
    spec_path = tmp_path / f"{preset}.json"
    spec_path.write_text(load_preset(preset).model_dump_json())
    survivors = [u for u in UAVS if u not in killed]
    mission_id = _start_mission(system, spec_path, {"host-a": survivors, "host-b": killed})
    system.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": TIME_SCALE})
    time.sleep(5.0)  # ~100 s of mission time: not converged yet
    killed_ns = time.time_ns()
    system.kill("host-b")

    def lost() -> dict[str, dict[str, Any]]:
        return {e["detail"]["uav_id"]: e for e in system.events(mission_id) if e["type"] == "uav.lost"}

    assert wait_until(lambda: set(lost()) == set(killed), 10), system.all_logs()
    for u, ev in lost().items():  # every UAV of the killed host
        print(f"{preset}: {u} lost {(ev['stamp_ns'] - killed_ns) * 1e-9:.3f} s after the kill")
        assert (ev["stamp_ns"] - killed_ns) * 1e-9 < 3.0, ev
    replans = [e for e in system.events(mission_id) if e["type"] == "mission.replanned"]
    assert replans and sorted(replans[-1]["detail"]["slot_ids"]) == survivors
    assert math.isclose(replans[-1]["detail"]["spacing_deg"], spacing_deg)

    m = system.api("GET", f"/api/v1/missions/{mission_id}")
    assert m["state"] == "running" and len(m["uavs"]) == len(survivors)
    assert all(math.isclose(u["spacing_deg"], spacing_deg) for u in m["uavs"])
    n = len(survivors)
    assert wait_until(lambda: _converged(system, mission_id, n) is not None, 150, 0.5), system.all_logs()
    conv = _converged(system, mission_id, n)
    assert conv is not None and conv["detail"]["spacing_error_max_deg"] < 1.0
    assert conv["detail"]["slot_ids"] == replans[-1]["detail"]["slot_ids"]


class Observer:
    """A Zenoh peer of the test recording every UAV state (it keeps hearing the agents' peers
    directly when the router, inside the server, is gone: DESIGN §4)."""

    def __init__(self, router: str) -> None:
        import threading

        import zenoh

        from protocol import UavState, decode
        from protocol.zenoh_config import build_config

        self.lock = threading.Lock()
        self.states: list[Any] = []
        self.session = zenoh.open(build_config(mode="peer", connect=[router]))

        def on_sample(sample: zenoh.Sample) -> None:
            st = decode(sample.payload.to_bytes(), UavState)
            with self.lock:
                self.states.append((time.monotonic(), st))

        self.sub = self.session.declare_subscriber("skyring/uav/*/state", on_sample)

    def between(self, t0: float, t1: float) -> list[Any]:
        with self.lock:
            return [st for t, st in self.states if t0 <= t <= t1]

    def host_commands(self, host: str) -> int:
        """How many commands the agent host has applied (its own stats queryable)."""
        import json

        for _ in range(5):
            for r in self.session.get(f"skyring/agent/{host}/stats", timeout=5.0):
                if r.ok is not None:
                    return int(json.loads(r.ok.payload.to_bytes())["commands"])
            time.sleep(0.2)
        raise AssertionError(f"no stats from {host}")

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]


def _spacing_error_deg(states: list[Any]) -> float:
    """Max |gap - 90 deg| of the newest state per UAV, in slot order (bearings from the agents)."""
    newest = {st.uav_id: st for st in states}
    by_slot = sorted(newest.values(), key=lambda st: st.slot)
    b = [st.bearing_rad for st in by_slot]
    gaps = [math.degrees((b[(i + 1) % 4] - b[i]) % (2 * math.pi)) for i in range(4)]
    return max(abs(g - 90.0) for g in gaps)


def test_a_killed_server_comes_back_and_the_formation_never_stopped(system: System, ring_spec: Path) -> None:
    mission_id = _start_mission(system, ring_spec, {"host-a": ["uav-1", "uav-2"], "host-b": ["uav-3", "uav-4"]})
    observer = Observer(system.router)
    try:
        system.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": TIME_SCALE})
        assert wait_until(lambda: all(
            system.api("GET", f"/api/v1/uavs/{u}")["mode"] == "tracking" for u in UAVS), 10)  # fmt: skip
        time.sleep(5.0)  # ~100 s of mission time: spacing far from converged (it settles at 257 s)
        before = {u: system.api("GET", f"/api/v1/uavs/{u}")["last_state"] for u in UAVS}
        commands_before = {h: observer.host_commands(h) for h in ("host-a", "host-b")}
        system.kill("server")
        killed = time.monotonic()
        down_s = 4.0
        time.sleep(down_s)
        restart = time.monotonic()
        restart_ns = time.time_ns()
        system.serve(wait_for="/healthz")  # the API answers; readiness (storage worker) may follow
        api_s = time.monotonic() - restart

        def recovered() -> dict[str, Any] | None:
            m = system.api("GET", f"/api/v1/missions/{mission_id}")
            ev = next((e for e in system.events(mission_id) if e["type"] == "mission.recovered"), None)
            return ev if m["state"] == "running" else None

        assert wait_until(lambda: recovered() is not None, RECOVERY_MARGIN_S, 0.05), system.all_logs()
        ev = recovered()
        assert ev is not None
        # the moment the station took the mission over again (its clock, this machine's) since the respawn;
        # the figure is printed; the assertion holds only the margin of a loaded machine
        took_s = (ev["stamp_ns"] - restart_ns) * 1e-9
        print(f"running again {took_s:.2f} s after the restart (API answering after {api_s:.2f} s)")
        assert took_s <= RECOVERY_MARGIN_S, f"running again after {took_s:.1f} s"
        assert sorted(ev["detail"]["flying"]) == UAVS and ev["detail"]["restarted"] == [], ev
        assert ev["detail"]["results"] == {}  # no UAV was re-assigned: the server says so ...

        # while the server was down the agents kept flying the mission on their own, with spacing control
        down = observer.between(killed + 0.5, restart)
        per_uav = {u: [st for st in down if st.uav_id == u] for u in UAVS}
        for u, sts in per_uav.items():
            assert len(sts) >= 0.8 * 10 * (down_s - 0.5), (u, len(sts))
            assert all(st.mode == "tracking" and st.mission_id == mission_id for st in sts), u
            assert not any(st.degraded for st in sts), f"{u} lost its neighbours with the router"
        early = _spacing_error_deg([st for st in down if st.t_s <= down[0].t_s + 5.0])
        late = _spacing_error_deg(down)
        print(f"spacing error while the server was down: {early:.2f} -> {late:.2f} deg")
        assert early > 2.0 and late < 0.7 * early, (early, late)

        # telemetry continues: same mission, tracking, seq and mission time moved on by the downtime
        assert wait_until(lambda: all(system.api("GET", f"/api/v1/uavs/{u}")["link"] == "active" for u in UAVS), 10)
        for u in UAVS:
            after = system.api("GET", f"/api/v1/uavs/{u}")["last_state"]
            assert after["mission_id"] == mission_id and after["mode"] == "tracking"
            assert after["seq"] > before[u]["seq"] + down_s * 10 * 0.8
            assert after["t_s"] - before[u]["t_s"] > down_s * TIME_SCALE * 0.8
        # ... and the agents too: not one command reached them since before the kill
        assert {h: observer.host_commands(h) for h in commands_before} == commands_before
        # the new server stores the telemetry that comes after its start, for every UAV
        with sqlite3.connect(system.workdir / "skyring.db") as db:
            stored_after = dict(db.execute(
                "SELECT uav_id, COUNT(*) FROM telemetry WHERE received_ns > ? AND mission_id = ? GROUP BY uav_id",
                (restart_ns, mission_id)).fetchall())  # fmt: skip
        assert set(stored_after) == set(UAVS) and min(stored_after.values()) >= 10, stored_after
        assert wait_until(lambda: _converged(system, mission_id, 4) is not None, 120, 0.5), system.all_logs()
    finally:
        observer.close()


def test_a_killed_storage_worker_is_replaced_and_no_uav_is_lost_for_it(system: System, ring_spec: Path) -> None:
    """SIGKILL the storage worker mid-mission: it relays the states the fleet watch uses, so while it
    restarts the station hears nothing — and must not call the fleet stale or lost for that. The new
    worker stores what comes next; the mission runs on untouched."""
    mission_id = _start_mission(system, ring_spec, {"host-a": ["uav-1", "uav-2"], "host-b": ["uav-3", "uav-4"]})
    system.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": TIME_SCALE})
    assert wait_until(lambda: all(
        system.api("GET", f"/api/v1/uavs/{u}")["mode"] == "tracking" for u in UAVS), 10)  # fmt: skip
    server_pid = system.procs["server"].pid
    worker = storage_worker_pid(server_pid)
    assert worker is not None

    def metric(name: str) -> float:
        return next(float(line.split()[1]) for line in _metrics(system) if line.startswith(name + " "))

    assert metric("skyring_storage_feeding") == 1.0
    written_before = metric("skyring_telemetry_written_total")
    os.kill(worker, signal.SIGKILL)
    killed_ns = time.time_ns()
    assert wait_until(lambda: (p := storage_worker_pid(server_pid)) is not None and p != worker, 20), system.all_logs()
    assert wait_until(lambda: metric("skyring_storage_feeding") == 1.0, 20), system.all_logs()
    fed_again_s = (time.time_ns() - killed_ns) * 1e-9
    print(f"storage worker replaced and relaying again {fed_again_s:.2f} s after the kill")
    time.sleep(4.0)  # longer than lost_after_s (3 s) after the feed came back

    link_events = [
        e for e in system.events(mission_id)
        if e["type"] in ("uav.stale", "uav.lost") and e["stamp_ns"] >= killed_ns
    ]  # fmt: skip
    assert link_events == [], (link_events, system.log("server"))
    fleet = {u["uav_id"]: u["link"] for u in system.api("GET", "/api/v1/uavs")["uavs"]}
    assert all(fleet[u] == "active" for u in UAVS), fleet
    mission = system.api("GET", f"/api/v1/missions/{mission_id}")
    assert mission["state"] == "running" and sorted(u["uav_id"] for u in mission["uavs"]) == UAVS, mission
    assert metric("skyring_storage_worker_restarts_total") == 1.0
    assert metric("skyring_telemetry_written_total") > written_before + 4 * 10 * 3  # 4 UAVs, 10 Hz, >= 3 s
    with sqlite3.connect(system.workdir / "skyring.db") as db:
        after = dict(db.execute(
            "SELECT uav_id, COUNT(*) FROM telemetry WHERE received_ns > ? GROUP BY uav_id",
            (killed_ns + int(fed_again_s * 1e9),),
        ).fetchall())  # fmt: skip
    assert all(after.get(u, 0) >= 30 for u in UAVS), after  # stored by the new worker
