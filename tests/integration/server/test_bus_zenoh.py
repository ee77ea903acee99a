"""The formation manager over REAL Zenoh with REAL agent processes (DESIGN §1, §4, §7).

A router opened in this process carries the ground station's ZenohBus; two agent hosts
(``skyring agent --from-spec``: one with uav-1..uav-3, one with uav-4) and the target process
connect to it on loopback. The paper's 4-UAV ring (preset ``paper-4uav-ring``, seed §V.A) is
assigned and started at time scale 20 through FormationManager + ZenohBus. After ~12 s wall the
host of uav-4 is killed with SIGKILL: the registry must mark it lost within 3 s, the manager
re-plans the ring to 3 UAVs (acked), and the survivors, seen only through the states the bus
receives, must converge to even 120 deg gaps on the 300 m circle within +600 s of mission time.
A second scenario freezes a host (SIGSTOP: its link and token stay up) so that only the age of
its states can show it stale (1 s) and then lost (3 s); the chain is re-linked around it.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from protocol import ENCODING, Command, GcsEvent, Keys, UavState, decode, encode
from protocol.mission import MissionSpec
from protocol.presets import load_preset
from protocol.zenoh_config import build_config, free_loopback_port, has_match, open_router
from server.bus.base import BusError, StateCallbacks
from server.bus.zenoh_bus import ZenohBus
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.supervisor import FleetSupervisor
from sim_core.angles import TWO_PI
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(120)

TIME_SCALE = 20.0
KILL_AFTER_WALL_S = 12.0
CONVERGE_WITHIN_MISSION_S = 600.0
HOSTS = {"host-a": ["uav-1", "uav-2", "uav-3"], "host-b": ["uav-4"]}
SURVIVORS_IN_SLOT_ORDER = ["uav-1", "uav-3", "uav-2"]  # ring slots 1, 3, 2, 4 without uav-4


@dataclass
class Recorder:
    """States of tracking UAVs, keyed by their 10 Hz mission-time grid instant (thread-safe)."""

    mission_id: str
    lock: threading.Lock = field(default_factory=threading.Lock)
    by_instant: dict[int, dict[str, UavState]] = field(default_factory=lambda: defaultdict(dict))

    def __call__(self, st: UavState) -> None:
        if st.mission_id != self.mission_id or st.mode != "tracking" or st.range_m is None:
            return
        with self.lock:
            self.by_instant[round(st.t_s * 10)][st.uav_id] = st

    def aligned(self, ids: list[str], since_t_s: float) -> list[tuple[float, list[UavState]]]:
        """Instants since ``since_t_s`` at which every one of ``ids`` published, oldest first."""
        with self.lock:
            rows = [(k / 10, [row[u] for u in ids]) for k, row in self.by_instant.items() if all(u in row for u in ids)]
        return sorted(r for r in rows if r[0] >= since_t_s)


def _gaps_deg(states: list[UavState]) -> list[float]:
    """CCW gaps in slot order (wrapped bearing differences, deg)."""
    b = [s.bearing_rad or 0.0 for s in states]
    return [math.degrees((b[(k + 1) % len(b)] - b[k]) % TWO_PI) for k in range(len(b))]


def _trace(recorder: Recorder, ids: list[str], since_t_s: float, every: int = 40) -> str:
    """A few aligned instants (slots, degraded flags, gaps, ranges) for a failure message."""
    rows = recorder.aligned(ids, since_t_s)
    lines = [
        f"t={t:7.1f} slots={[s.slot for s in sts]} degraded={[s.degraded for s in sts]} "
        f"gaps={[round(g, 1) for g in _gaps_deg(sts)]} ranges={[round(s.range_m or 0.0, 1) for s in sts]}"
        for t, sts in rows[::every] + rows[-1:]
    ]
    return "\n".join(lines) if lines else "no aligned instants"


def _even(states: list[UavState]) -> bool:
    return all(abs(g - 120.0) < 2.0 for g in _gaps_deg(states)) and all(
        abs((s.range_m or 0.0) - 300.0) < 2.0 for s in states
    )


@dataclass
class Station:
    router: zenoh.Session
    endpoint: str
    keys: Keys
    bus: ZenohBus
    registry: FleetRegistry
    manager: FormationManager
    supervisor: FleetSupervisor
    log_dir: Path
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def spawn(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        log = (self.log_dir / f"{name}.log").open("wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(
            [sys.executable, "-m", "skyring.cli", *args, "--connect", self.endpoint],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        )
        log.close()
        self.procs[name] = proc
        return proc

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(self.log_dir.glob("*.log")))


@pytest.fixture
def station(tmp_path: Path) -> Iterator[Station]:
    port = free_loopback_port()
    router = open_router(port)
    keys = Keys()
    bus = ZenohBus(router, keys)
    registry = FleetRegistry()
    manager = FormationManager(bus, registry)
    inbox = BusInbox(bus)
    st = Station(
        router, f"tcp/127.0.0.1:{port}", keys, bus, registry, manager, FleetSupervisor(manager, inbox), tmp_path
    )
    try:
        yield st
    finally:
        for p in st.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in st.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        inbox.close()
        bus.close()
        router.close()  # type: ignore[no-untyped-call]


def test_ring_mission_survives_a_killed_host(station: Station) -> None:
    spec = load_preset("paper-4uav-ring")
    spec_path = station.log_dir / "spec.json"
    spec_path.write_text(spec.model_dump_json())
    mission = station.manager.create(spec, "ring-kill")
    recorder = Recorder(mission.id)
    station.bus.on_state(recorder)
    # an independent client listens to the ground station's events on the wire
    listener = zenoh.open(build_config(mode="peer", connect=[station.endpoint]))
    heard: list[GcsEvent] = []
    heard_lock = threading.Lock()

    def on_event(sample: zenoh.Sample) -> None:
        ev = decode(sample.payload.to_bytes(), GcsEvent)
        with heard_lock:
            heard.append(ev)

    events_sub = listener.declare_subscriber(station.keys.gcs_events, on_event)
    try:
        for host, ids in HOSTS.items():
            station.spawn(
                host,
                ["agent", "--from-spec", str(spec_path), "--host-id", host, *[a for u in ids for a in ("--id", u)]],
            )
        t_spawn = time.monotonic()
        sup, reg = station.supervisor, station.registry

        def all_active() -> bool:
            sup.step()
            recs = [reg.get(u) for u in spec_ids(spec)]
            return all(r is not None and r.link == "active" and r.last_state is not None for r in recs)

        assert wait_until(all_active, 45.0, 0.05), f"agents not heard\n{station.logs()}"
        print(f"\nfleet heard (4 UAVs active, token + state) {time.monotonic() - t_spawn:.2f} s after spawning")
        assert wait_until(station.bus.has_event_subscribers, 5.0)

        now = time.time_ns()
        t0 = now + 1_000_000_000
        station.spawn(
            "target",
            ["target", "--id", "target-1", "--position", "0,0", "--velocity", "0,0", "--t0-ns", str(t0),
             "--time-scale", str(TIME_SCALE)],
        )  # fmt: skip
        t_start = time.monotonic()
        started = station.manager.start(mission.id, now, time_scale=TIME_SCALE, lead_s=1.0)
        print(f"start: assign + start of 4 UAVs took {time.monotonic() - t_start:.3f} s")
        assert {u: (r.op, r.outcome) for u, r in started.results.items()} == {
            u: ("start", "ok") for u in ["uav-1", "uav-3", "uav-2", "uav-4"]
        }, started.results
        assert started.replan is None and mission.state == "running" and mission.active == set(spec_ids(spec))
        assert t0 == mission.t0_ns

        def tracking_all() -> bool:
            sup.step()
            recs = [reg.get(u) for u in spec_ids(spec)]
            return all(
                r is not None and r.link == "active" and r.mode == "tracking" and r.mission_id == mission.id
                for r in recs
            )

        assert wait_until(tracking_all, 10.0, 0.05), [reg.get(u) for u in spec_ids(spec)]

        def mission_s() -> float:
            return (time.time_ns() - t0) * 1e-9 * TIME_SCALE

        assert wait_until(lambda: sup.step() is not None and mission_s() >= KILL_AFTER_WALL_S * TIME_SCALE, 20.0, 0.05)
        last_before = recorder.aligned(["uav-1", "uav-3", "uav-2", "uav-4"], 0.0)[-1]
        print(
            f"before the kill (t = {last_before[0]:.1f} s): gaps {[round(g, 1) for g in _gaps_deg(last_before[1])]} deg"
        )

        t_kill_s = mission_s()
        t_kill = time.monotonic()
        station.procs["host-b"].kill()  # SIGKILL: uav-4's host dies without a word
        losses = []
        step_s: list[float] = []

        def lost_seen() -> bool:
            t = time.monotonic()
            losses.extend(sup.step().losses)
            step_s.append(time.monotonic() - t)
            return bool(losses)

        assert wait_until(lost_seen, 3.0, 0.02), f"uav-4 not lost within 3 s: {reg.get('uav-4')}"
        detected_s = time.monotonic() - t_kill
        rec4 = reg.get("uav-4")
        assert rec4 is not None and rec4.link == "lost"
        (loss,) = losses
        assert loss.mission is mission and loss.replan is not None
        replan = loss.replan
        print(
            f"uav-4 lost {detected_s * 1000:.0f} ms after the kill ({rec4.reason}); "
            f"the step that re-planned ({len(replan.results)} assigns) took {step_s[-1] * 1000:.0f} ms"
        )
        assert {u: r.outcome for u, r in replan.results.items()} == dict.fromkeys(SURVIVORS_IN_SLOT_ORDER, "ok")
        assert (
            mission.slot_ids == SURVIVORS_IN_SLOT_ORDER and [u.id for u in mission.spec.uavs] == SURVIVORS_IN_SLOT_ORDER
        )
        assert all(p.spacing_rad == pytest.approx(TWO_PI / 3) for p in mission.plans)

        t_replan_s, t_replan = mission_s(), time.monotonic()
        converged: list[float] = []
        refreshed: dict[str, float] = {}

        def even_gaps() -> bool:
            for r in sup.step().refreshes:
                assert all(x.ok for x in r.results.values()), r.results
                refreshed.update(dict.fromkeys(r.results, time.monotonic() - t_replan))
            rows = recorder.aligned(SURVIVORS_IN_SLOT_ORDER, t_replan_s)
            run = 0
            for t, sts in rows:
                # the agents must fly the new plan: slots 0, 1, 2 of the 3-UAV ring
                if [s.slot for s in sts] != [0, 1, 2]:
                    run = 0
                    continue
                run = run + 1 if _even(sts) else 0
                if run >= 20:  # 2 s of mission time in a row, not a passing crossing
                    converged.append(t)
                    return True
            return False

        assert wait_until(even_gaps, CONVERGE_WITHIN_MISSION_S / TIME_SCALE + 5.0, 0.1), (
            f"no even 120 deg ring after the re-plan:\n{_trace(recorder, SURVIVORS_IN_SLOT_ORDER, t_kill_s - 5.0)}"
        )
        assert converged[0] - t_kill_s <= CONVERGE_WITHIN_MISSION_S
        # uav-1 and uav-2 got a new neighbour (each other): their gaps were refreshed once they heard it
        assert set(refreshed) == {"uav-1", "uav-2"}, refreshed
        print(f"gap refresh sent {max(refreshed.values()) * 1000:.0f} ms after the re-plan")
        final = recorder.aligned(SURVIVORS_IN_SLOT_ORDER, converged[0])[-1][1]
        print(
            f"kill at t = {t_kill_s:.1f} s, even 120 deg gaps from t = {converged[0]:.1f} s "
            f"(+{converged[0] - t_kill_s:.1f} s mission, {(converged[0] - t_kill_s) / TIME_SCALE:.1f} s wall); "
            f"gaps {[round(g, 2) for g in _gaps_deg(final)]} deg, ranges {[round(s.range_m or 0, 2) for s in final]} m"
        )
        assert all(reg.get(u).link == "active" for u in SURVIVORS_IN_SLOT_ORDER)  # type: ignore[union-attr]
        with heard_lock:
            types = [e.type for e in heard if e.mission_id == mission.id]
        for wanted in ("mission.started", "uav.lost", "mission.replanned", "mission.gaps_refreshed"):
            assert wanted in types, types
        assert station.bus.malformed.total == 0
    finally:
        events_sub.undeclare()  # type: ignore[no-untyped-call]
        listener.close()  # type: ignore[no-untyped-call]


def test_a_frozen_host_goes_stale_then_lost_by_age_and_the_chain_is_relinked(station: Station) -> None:
    """SIGSTOP keeps the host's TCP link and token (Zenoh lease 10 s): only the state age can tell."""
    spec = load_preset("paper-4uav-chain")
    spec_path = station.log_dir / "spec.json"
    spec_path.write_text(spec.model_dump_json())
    mission = station.manager.create(spec, "chain-freeze")
    for host, ids in HOSTS.items():
        station.spawn(
            host, ["agent", "--from-spec", str(spec_path), "--host-id", host, *[a for u in ids for a in ("--id", u)]]
        )
    sup, reg = station.supervisor, station.registry

    def active(ids: list[str]) -> bool:
        sup.step()
        return all((r := reg.get(u)) is not None and r.link == "active" and r.last_state is not None for u in ids)

    assert wait_until(lambda: active(spec_ids(spec)), 45.0, 0.05), station.logs()
    started = station.manager.start(mission.id, time.time_ns(), time_scale=TIME_SCALE, lead_s=0.5)
    assert all(r.ok for r in started.results.values()), started.results
    assert mission.slot_ids == ["uav-1", "uav-2", "uav-3", "uav-4"]  # uav-4 leads
    leader = station.procs["host-b"]
    os.kill(leader.pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    seen: dict[str, float] = {}
    try:

        def lost_by_age() -> bool:
            for ev in sup.step().events:
                if ev.detail.get("uav_id") == "uav-4" and ev.type in ("uav.stale", "uav.lost"):
                    seen.setdefault(ev.type, time.monotonic())
            return "uav.lost" in seen

        assert wait_until(lost_by_age, 5.0, 0.02), (seen, reg.get("uav-4"))
        frozen = reg.get("uav-4")
        assert frozen is not None
        # the registry judges by the age of the last state it heard, which arrived up to one
        # publish period before the SIGSTOP: measure from that sample, not from the signal
        last_heard = frozen.last_seen_mono_s
        assert last_heard <= t_stop + 0.2, (last_heard, t_stop)  # nothing heard from a stopped process
        stale_age, lost_age = seen["uav.stale"] - last_heard, seen["uav.lost"] - last_heard
        print(
            f"\nfrozen host: uav-4 stale {stale_age:.2f} s, lost {lost_age:.2f} s after its last state "
            f"({t_stop - last_heard:.2f} s before SIGSTOP)"
        )
        assert 1.0 <= stale_age < 1.5 and 3.0 <= lost_age < 3.5
        rec = reg.get("uav-4")
        assert rec is not None and rec.token is True and rec.reason.startswith("no state for 3.")
        assert mission.slot_ids == ["uav-1", "uav-2", "uav-3"]
        assert [p.uav_id for p in mission.plans] == mission.slot_ids
        assert mission.plan_of("uav-3") is not None and mission.plan_of("uav-3").neighbour_ids == ()  # type: ignore[union-attr]
        assert mission.plan_of("uav-1").neighbour_ids == ("uav-2",)  # type: ignore[union-attr]

        def relinked() -> bool:
            sup.step()
            st = [reg.get(u) for u in mission.slot_ids]
            return all(r is not None and r.last_state is not None and r.last_state.slot == k for k, r in enumerate(st))

        assert wait_until(relinked, 5.0, 0.05), [reg.get(u) for u in mission.slot_ids]
    finally:
        os.kill(leader.pid, signal.SIGCONT)
    # the thawed UAV is heard again, but is not put back into the formation by itself
    came_back: list[str] = []

    def back() -> bool:
        came_back.extend(e.type for e in sup.step().events if e.detail.get("uav_id") == "uav-4")
        return "uav.active" in came_back

    assert wait_until(back, 5.0, 0.05), came_back
    assert mission.slot_ids == ["uav-1", "uav-2", "uav-3"] and "uav-4" in mission.removed


def spec_ids(spec: MissionSpec) -> list[str]:
    return [u.id for u in spec.uavs]


def test_bad_state_payloads_are_counted_and_good_ones_delivered() -> None:
    port = free_loopback_port()
    with open_router(port) as router, ZenohBus(router, Keys()) as bus:
        got: list[str] = []
        bus.on_state(lambda s: got.append(s.uav_id))
        peer = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            pubs = {u: peer.declare_publisher(f"skyring/uav/{u}/state", encoding=ENCODING) for u in ("uav-1", "uav-2")}
            assert wait_until(lambda: all(has_match(p) for p in pubs.values()), 5.0)
            good = UavState(
                uav_id="uav-1", seq=0, t_s=0.0, stamp_ns=1, x_m=1.0, y_m=2.0, z_m=3.0, heading_rad=0.0,
                airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
            )  # fmt: skip
            for key, payload in [
                ("uav-1", b"{not json"),
                ("uav-1", encode(good).replace(b'"v":1', b'"v":2')),
                ("uav-2", encode(good)),  # a valid state on another UAV's key
                ("uav-1", encode(good)),
            ]:
                pubs[key].put(payload)
                time.sleep(0.1)
            assert wait_until(lambda: bus.malformed.total == 3 and got == ["uav-1"], 5.0), (bus.malformed.counts(), got)
            assert bus.malformed.count("skyring/uav/uav-2/state") == 1
        finally:
            peer.close()  # type: ignore[no-untyped-call]


def test_without_a_state_subscriber_states_are_not_heard_but_liveliness_is() -> None:
    """states=SOURCE (the ground station, whose ingest is its source of states): the bus declares no
    state subscriber, so a published state reaches no callback unless the source delivers it;
    liveliness still works."""
    port = free_loopback_port()
    source = StateCallbacks()
    with open_router(port) as router, ZenohBus(router, Keys(), states=source) as bus:
        got: list[int] = []
        alive: list[tuple[str, bool]] = []
        bus.on_state(lambda s: got.append(s.seq))
        bus.on_liveliness(lambda u, a: alive.append((u, a)))
        peer = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            pub = peer.declare_publisher("skyring/uav/uav-7/state", encoding=ENCODING)
            probe = router.declare_subscriber("skyring/uav/*/state", lambda s: None)  # something to match
            assert wait_until(lambda: has_match(pub), 5.0)
            probe.undeclare()  # type: ignore[no-untyped-call]
            time.sleep(0.3)
            assert not has_match(pub), "the bus declared a state subscriber"
            token = peer.liveliness().declare_token("skyring/alive/uav/uav-7")
            assert wait_until(lambda: ("uav-7", True) in alive, 5.0), alive
            for seq in range(20):
                pub.put(encode(UavState(
                    uav_id="uav-7", seq=seq, t_s=0.0, stamp_ns=1, x_m=1.0, y_m=2.0, z_m=3.0, heading_rad=0.0,
                    airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
                )))  # fmt: skip
            time.sleep(0.3)
            assert got == []
            source.deliver([UavState(
                uav_id="uav-7", seq=99, t_s=0.0, stamp_ns=1, x_m=1.0, y_m=2.0, z_m=3.0, heading_rad=0.0,
                airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
            )])  # fmt: skip
            assert got == [99]
            token.undeclare()  # type: ignore[no-untyped-call]
        finally:
            peer.close()  # type: ignore[no-untyped-call]


def test_a_command_to_nobody_ends_at_once_with_a_reason() -> None:
    port = free_loopback_port()
    with open_router(port) as router, ZenohBus(router, Keys()) as bus:
        cmd = Command(op="hold", command_id="c-1", stamp_ns=1, t_s=0.0)
        t = time.monotonic()
        answer = bus.send_command("uav-404", cmd, 2.0)
        assert time.monotonic() - t < 1.0
        assert isinstance(answer, BusError)
        assert answer.reason == "no reply: nothing answers on skyring/uav/uav-404/cmd"
