"""Formation manager over the in-memory bus: start, loss, join, recovery (CONTROL_SPEC §9, DESIGN §1, §3, §7).

Expected slots, neighbours and gaps come from sim_core.formation (the planner the agents'
``skyring swarm`` also uses) for the paper's 4-UAV presets, seed §V.A.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from protocol import Command, UavState, encode
from protocol.control import control_params
from protocol.mission import MissionSpec, layout
from protocol.presets import load_preset
from server.bus.memory_bus import Ack, InMemoryBus, Refuse, Silent
from server.clock import ManualClock
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager, JoinError
from server.formation.mission import Mission
from server.formation.supervisor import FleetSupervisor
from sim_core.angles import TWO_PI
from sim_core.formation import graph_of, plan_formation

StateFactory = Callable[..., UavState]
"""The ``make_state`` fixture (conftest)."""

RING_ORDER = ["uav-1", "uav-3", "uav-2", "uav-4"]
"""paper-4uav-ring: ccw slot order of the initial bearings 45, 135, 216.9, 351.9 deg."""
CHAIN_ORDER = ["uav-1", "uav-2", "uav-3", "uav-4"]
"""paper-4uav-chain: as listed."""


@pytest.fixture
def sleeps() -> list[float]:
    return []


@pytest.fixture
def manager(bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, sleeps: list[float]) -> FormationManager:
    return FormationManager(bus, registry, clock=clock, sleep=sleeps.append)


def _pos(bearing_deg: float, radius_m: float = 300.0) -> tuple[float, float]:
    b = math.radians(bearing_deg)
    return radius_m * math.cos(b), radius_m * math.sin(b)


def _fly(
    registry: FleetRegistry, make_state: StateFactory, m: Mission, bearings_deg: dict[str, float], **fields: object
) -> None:
    """Registry states of UAVs tracking ``m`` at these bearings on the 300 m circle."""
    for u, b in bearings_deg.items():
        x, y = _pos(b)
        plan = m.plan_of(u)
        registry.observe_state(
            make_state(
                u,
                x,
                y,
                mode="tracking",
                mission_id=m.id,
                slot=plan.slot if plan else None,
                range_m=300.0,
                bearing_rad=math.radians(b),
                **fields,
            )
        )


def _assign(bus: InMemoryBus, uav_id: str) -> Command:
    sent = bus.sent_to(uav_id, "assign")
    assert sent, f"no assign to {uav_id}"
    return sent[-1]


def _start(manager: FormationManager, clock: ManualClock, preset: str, mission_id: str = "m1") -> Mission:
    manager.create(load_preset(preset), mission_id)
    manager.start(mission_id, clock.wall_ns(), time_scale=20.0, lead_s=1.0)
    return manager.get(mission_id)


def test_a_mission_created_without_an_id_gets_one_from_the_one_generator(
    manager: FormationManager, monkeypatch: pytest.MonkeyPatch
) -> None:
    import server.formation.manager as manager_module
    from protocol.keys import new_mission_id
    from server.store import repo

    assert manager_module.new_mission_id is new_mission_id is repo.new_mission_id
    monkeypatch.setattr(manager_module, "new_mission_id", lambda: "m-0123456789ab")
    assert manager.create(load_preset("paper-4uav-ring")).id == "m-0123456789ab"


# -- start ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("preset", "order"), [("paper-4uav-chain", CHAIN_ORDER), ("paper-4uav-ring", RING_ORDER)])
def test_start_assigns_the_planned_slots_neighbours_and_gaps(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock, preset: str, order: list[str]
) -> None:
    spec = load_preset(preset)
    now = clock.wall_ns()
    manager.create(spec, "m1", target_id="target-7")
    r = manager.start("m1", now, time_scale=20.0, lead_s=1.0)
    m = manager.get("m1")
    expected = plan_formation(*layout(spec))
    assert m.slot_ids == order == [p.uav_id for p in expected]
    assert m.state == "running" and m.active == set(order) and m.t0_ns == now + 1_000_000_000
    graph = graph_of(spec.architecture, order)
    for p in expected:
        cmd = _assign(bus, p.uav_id)
        assert (cmd.mission_id, cmd.slot, cmd.neighbour_ids) == ("m1", p.slot, p.neighbour_ids)
        assert cmd.spacing_rad == pytest.approx(TWO_PI / 4)
        assert (
            cmd.gap_prev_rad == pytest.approx(p.gap_prev_rad)
            if p.gap_prev_rad is not None
            else cmd.gap_prev_rad is None
        )
        assert (
            cmd.gap_next_rad == pytest.approx(p.gap_next_rad)
            if p.gap_next_rad is not None
            else cmd.gap_next_rad is None
        )
        assert (cmd.t0_ns, cmd.time_scale, cmd.target_id, cmd.control) == (
            now + 1_000_000_000,
            20.0,
            "target-7",
            control_params(spec),
        )
        assert sorted(cmd.neighbour_ids or ()) == graph.neighbour_ids(p.uav_id)  # edges are subscriptions
        assert [c.op for c in bus.sent_to(p.uav_id)] == ["assign", "start"]
    assert {u: x.op for u, x in r.results.items()} == dict.fromkeys(order, "start")
    assert [e.type for e in bus.events] == ["mission.started"]
    detail = bus.events[0].detail
    assert detail["slot_ids"] == order and detail["edges"] == [list(e) for e in graph.edges()]
    encode(bus.events[0])  # the event is valid on the wire


def test_ring_gaps_use_the_current_bearings_when_known(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    spec = load_preset("paper-4uav-ring")
    # the UAVs drifted from their spec positions; uav-4 has not reported
    now_deg = {"uav-1": 60.0, "uav-3": 150.0, "uav-2": 200.0}
    for u, b in now_deg.items():
        registry.observe_state(make_state(u, *_pos(b, 700.0)))
    manager.create(spec, "m1")
    manager.start("m1", clock.wall_ns())
    uav4_initial = math.atan2(-100.0, 700.0)
    bearings = [math.radians(now_deg[u]) if u in now_deg else uav4_initial for u in RING_ORDER]
    want = plan_formation("ring", RING_ORDER, bearings)
    for p in want:
        cmd = _assign(bus, p.uav_id)
        assert (cmd.gap_prev_rad, cmd.gap_next_rad) == pytest.approx((p.gap_prev_rad, p.gap_next_rad))
    assert _assign(bus, "uav-3").gap_prev_rad == pytest.approx(math.radians(90.0))
    assert manager.get("m1").slot_ids == RING_ORDER  # the order still comes from the spec


def test_silent_and_refusing_uavs_do_not_fail_the_others(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    bus.behave("uav-3", Silent())
    bus.behave("uav-4", Refuse("busy: tracking mission 'other'; release it first"), op="assign")
    bus.behave("uav-2", Refuse("cannot start from mode 'idle': no mission assigned"), op="start")
    manager.create(load_preset("paper-4uav-chain"), "m1")
    r = manager.start("m1", clock.wall_ns())
    m = manager.get("m1")
    assert m.state == "running" and m.active == {"uav-1"}
    got = {u: (x.op, x.outcome, x.reason) for u, x in r.results.items()}
    assert got == {
        "uav-1": ("start", "ok", ""),
        "uav-2": ("start", "refused", "cannot start from mode 'idle': no mission assigned"),
        "uav-3": ("assign", "no_reply", "no reply within 2 s"),
        "uav-4": ("assign", "refused", "busy: tracking mission 'other'; release it first"),
    }
    assert r.results["uav-3"].attempts == 3
    assert set(m.removed) == {"uav-2", "uav-3", "uav-4"}
    assert "busy: tracking mission 'other'" in m.removed["uav-4"]
    # nobody waits for neighbours that never flew: the one that started is re-planned alone
    assert r.replan is not None and m.slot_ids == ["uav-1"] and [u.id for u in m.spec.uavs] == ["uav-1"]
    assert _assign(bus, "uav-1").neighbour_ids == () and _assign(bus, "uav-1").spacing_rad == pytest.approx(TWO_PI)
    started = bus.events[0]
    assert started.type == "mission.started"
    assert started.detail["results"]["uav-4"]["reason"] == "busy: tracking mission 'other'; release it first"
    assert [e.type for e in bus.events] == ["mission.started", "mission.replanned"]


def test_retries_reuse_the_command_id(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock, sleeps: list[float]
) -> None:
    bus.queue("uav-2", Silent(), Silent(), Ack())
    m = _start(manager, clock, "paper-4uav-chain")
    attempts = bus.sent_to("uav-2", "assign")
    assert len(attempts) == 3 and len({c.command_id for c in attempts}) == 1
    assert m.state == "running" and "uav-2" in m.active
    assert sleeps == [0.2, 0.2]
    ids = [c.command_id for s in bus.sent for c in [s.command]]
    assert len(set(ids)) == 4 * 2  # every other command has its own id (4 assigns + 4 starts)


# -- loss -----------------------------------------------------------------------------------
def test_chain_loss_relinks_the_survivors_with_spacing_2pi_over_3(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-chain")
    before = len(bus.sent)
    (r,) = manager.on_lost("uav-2", "liveliness token deleted")
    assert m.slot_ids == ["uav-1", "uav-3", "uav-4"] and m.active == {"uav-1", "uav-3", "uav-4"}
    assert m.removed == {"uav-2": "liveliness token deleted"} and m.version == 2 and m.state == "running"
    new = [s.command for s in bus.sent[before:]]
    assert {c.op for c in new} == {"assign"} and len(new) == 3
    assert "uav-2" not in {s.uav_id for s in bus.sent[before:]}
    expect = {"uav-1": (0, ("uav-3",)), "uav-3": (1, ("uav-4",)), "uav-4": (2, ())}
    for u, (slot, nbs) in expect.items():
        cmd = _assign(bus, u)
        assert (cmd.slot, cmd.neighbour_ids) == (slot, nbs)
        assert cmd.spacing_rad == pytest.approx(TWO_PI / 3)
        assert cmd.control == control_params(m.spec) and [x.id for x in m.spec.uavs] == ["uav-1", "uav-3", "uav-4"]
        assert cmd.t0_ns == m.t0_ns and cmd.time_scale == m.time_scale  # same mission clock
    assert m.spec.n_uavs == 3 and MissionSpec.model_validate(m.spec.model_dump()) == m.spec
    assert [e.type for e in r.all_events()] == ["uav.lost", "mission.replanned"]
    replanned = r.all_events()[1].detail
    assert replanned["spacing_deg"] == pytest.approx(120.0) and replanned["slot_ids"] == m.slot_ids
    assert set(replanned["results"]) == {"uav-1", "uav-3", "uav-4"}
    assert [e.type for e in bus.events][-2:] == ["uav.lost", "mission.replanned"]


def test_ring_loss_closes_the_ring_with_gaps_from_current_bearings(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    _fly(registry, make_state, m, {"uav-1": 0.0, "uav-3": 90.0, "uav-2": 180.0, "uav-4": 270.0})
    manager.on_lost("uav-2")
    assert m.slot_ids == ["uav-1", "uav-3", "uav-4"]
    want = {
        "uav-1": (("uav-4", "uav-3"), 90.0, 90.0),
        "uav-3": (("uav-1", "uav-4"), 90.0, 180.0),
        "uav-4": (("uav-3", "uav-1"), 180.0, 90.0),
    }
    for u, (nbs, gp, gn) in want.items():
        cmd = _assign(bus, u)
        assert cmd.neighbour_ids == nbs
        assert cmd.spacing_rad == pytest.approx(TWO_PI / 3)
        assert (math.degrees(cmd.gap_prev_rad or 0.0), math.degrees(cmd.gap_next_rad or 0.0)) == pytest.approx((gp, gn))
    assert [u.id for u in m.spec.uavs] == ["uav-1", "uav-3", "uav-4"] and m.spec.ordering == "ccw"
    assert m.graph().edges() == graph_of("ring", ["uav-1", "uav-3", "uav-4"]).edges()


def test_ring_loss_without_current_bearings_leaves_gaps_to_the_agents(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    manager.on_lost("uav-4")
    assert m.slot_ids == ["uav-1", "uav-3", "uav-2"]
    cmd = _assign(bus, "uav-2")
    assert cmd.neighbour_ids == ("uav-3", "uav-1") and (cmd.gap_prev_rad, cmd.gap_next_rad) == (None, None)


def test_a_survivor_that_misses_the_replan_is_reported(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    bus.behave("uav-3", Silent())
    (r,) = manager.on_lost("uav-2")
    assert r.replan is not None
    assert {u: x.outcome for u, x in r.replan.results.items()} == {"uav-1": "ok", "uav-3": "no_reply", "uav-4": "ok"}
    assert "uav-3" in m.slot_ids  # still flying as far as we know; the registry will tell


def test_loss_outside_any_mission_is_only_an_event(manager: FormationManager, bus: InMemoryBus) -> None:
    (r,) = manager.on_lost("uav-9", "no state for 3.1 s")
    assert r.mission is None and r.results == {} and bus.sent == []
    assert [(e.type, e.mission_id, e.detail["uav_id"]) for e in r.events] == [("uav.lost", None, "uav-9")]


def test_running_by_uav_answers_missions_of_for_every_uav_at_once(
    manager: FormationManager, clock: ManualClock
) -> None:
    ring = _start(manager, clock, "paper-4uav-ring", "m1")
    manager.create(load_preset("paper-4uav-chain"), "m2")  # a draft flies nothing
    manager.on_lost("uav-2")
    by_uav = manager.running_by_uav()
    assert by_uav == {u: [ring] for u in ring.slot_ids} and set(by_uav) == {"uav-1", "uav-3", "uav-4"}
    for u in ("uav-1", "uav-2", "uav-3", "uav-4", "uav-9"):
        assert by_uav.get(u, []) == manager.missions_of(u)


def test_losing_every_uav_aborts_the_mission(manager: FormationManager, clock: ManualClock) -> None:
    m = _start(manager, clock, "paper-4uav-chain")
    for u in CHAIN_ORDER[:3]:
        manager.on_lost(u)
    assert m.slot_ids == ["uav-4"] and m.state == "running"
    (r,) = manager.on_lost("uav-4")
    assert m.state == "aborted" and m.slot_ids == [] and m.active == set()
    assert [e.type for e in r.all_events()] == ["uav.lost", "mission.aborted"]


def test_uavs_lost_together_are_replanned_once_per_mission(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    idle_before = len(bus.sent)
    gone = "liveliness token deleted"
    r, idle = manager.on_lost_all({"uav-2": gone, "uav-4": gone, "uav-9": "x"})
    assert r.mission is m and idle.mission is None and [e.detail["uav_id"] for e in idle.events] == ["uav-9"]
    assert m.slot_ids == ["uav-1", "uav-3"] and m.version == 2  # one re-plan, not two
    assert m.removed == {"uav-2": gone, "uav-4": gone}
    assert [e.type for e in r.all_events()] == ["uav.lost", "uav.lost", "mission.replanned"]
    replanned = r.all_events()[2].detail
    assert replanned["reason"] == "uav-2, uav-4 lost" and replanned["spacing_deg"] == pytest.approx(180.0)
    sent = bus.sent[idle_before:]
    assert sorted(s.uav_id for s in sent) == ["uav-1", "uav-3"] and {s.command.op for s in sent} == {"assign"}
    assert m.graph().edges() == graph_of("ring", ["uav-1", "uav-3"]).edges()


def test_the_supervisor_hands_the_losses_of_one_update_over_together(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    sup = FleetSupervisor(manager, BusInbox(bus, clock=clock))
    for u in ("uav-1", "uav-2", "uav-3", "uav-4"):
        bus.inject_liveliness(u, True)
    sup.step()
    for u in ("uav-2", "uav-3", "uav-4"):  # a host of three UAVs dies: its tokens go at once
        bus.inject_liveliness(u, False)
    step = sup.step()
    assert m.slot_ids == ["uav-1"] and m.version == 2
    assert [e.type for e in step.events].count("mission.replanned") == 1
    assert [e.detail["uav_id"] for e in step.events if e.type == "uav.lost"] == ["uav-2", "uav-3", "uav-4"]
    replanned = next(e for e in step.events if e.type == "mission.replanned")
    assert replanned.detail["reason"] == "uav-2, uav-3, uav-4 lost"


def test_spec_for_revalidates_the_new_spec() -> None:
    spec = load_preset("paper-4uav-chain")
    twice = [spec.uavs[0], spec.uavs[0]]
    with pytest.raises(ValueError, match="duplicate UAV id"):
        FormationManager.spec_for(spec, twice, None)
    new = FormationManager.spec_for(spec, [spec.uavs[2], spec.uavs[0]], ["uav-3", "uav-1"])
    assert [u.id for u in new.uavs] == ["uav-3", "uav-1"] and new.ordering == "as_listed"
    assert [p.uav_id for p in plan_formation(*layout(new))] == ["uav-3", "uav-1"]


# -- join -----------------------------------------------------------------------------------
def test_join_inserts_by_bearing_and_replans(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    _fly(registry, make_state, m, {"uav-1": 10.0, "uav-3": 100.0, "uav-2": 190.0, "uav-4": 280.0})
    registry.observe_state(make_state("uav-5", *_pos(150.0, 900.0), z_m=150.0, heading_rad=7.0))
    registry.update()
    before = len(bus.sent)
    r = manager.join("m1", "uav-5")
    assert m.slot_ids == ["uav-1", "uav-3", "uav-5", "uav-2", "uav-4"]
    assert m.active == set(m.slot_ids) and m.version == 2
    order = [(s.uav_id, s.command.op) for s in bus.sent[before:]]
    assert order[0] == ("uav-5", "assign") and order[-1] == ("uav-5", "start")
    assert sorted(order[1:-1]) == [(u, "assign") for u in sorted(RING_ORDER)]
    cmd = _assign(bus, "uav-5")
    assert (cmd.slot, cmd.neighbour_ids) == (2, ("uav-3", "uav-2"))
    assert cmd.spacing_rad == pytest.approx(TWO_PI / 5)
    assert (math.degrees(cmd.gap_prev_rad or 0), math.degrees(cmd.gap_next_rad or 0)) == pytest.approx((50.0, 40.0))
    newcomer = next(u for u in m.spec.uavs if u.id == "uav-5")
    assert newcomer.position_m == pytest.approx(_pos(150.0, 900.0)) and newcomer.altitude_m == 150.0
    assert 0.0 <= newcomer.heading_rad + math.pi <= TWO_PI
    assert _assign(bus, "uav-2").control == control_params(m.spec) and m.spec.n_uavs == 5
    assert _assign(bus, "uav-3").neighbour_ids == ("uav-1", "uav-5")
    assert [e.type for e in r.all_events()] == ["mission.replanned", "uav.joined"]


def test_join_chain_as_listed(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _start(manager, clock, "paper-4uav-chain")
    _fly(registry, make_state, m, {"uav-1": 0.0, "uav-2": 90.0, "uav-3": 180.0, "uav-4": 270.0})
    registry.observe_state(make_state("uav-5", *_pos(300.0)))
    registry.update()
    manager.join("m1", "uav-5")
    assert m.slot_ids == ["uav-1", "uav-2", "uav-3", "uav-4", "uav-5"]
    assert _assign(bus, "uav-4").neighbour_ids == ("uav-5",) and _assign(bus, "uav-5").neighbour_ids == ()
    assert [p.uav_id for p in plan_formation(*layout(m.spec))] == m.slot_ids


def test_join_refused_by_the_newcomer_changes_nothing(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    _fly(registry, make_state, m, {"uav-1": 10.0, "uav-3": 100.0, "uav-2": 190.0, "uav-4": 280.0})
    registry.observe_state(make_state("uav-5", *_pos(150.0)))
    registry.update()
    bus.behave("uav-5", Refuse("uav-5 is not one of the spec's UAVs"))
    before, spec = len(bus.sent), m.spec
    r = manager.join("m1", "uav-5")
    assert [s.uav_id for s in bus.sent[before:]] == ["uav-5"]
    assert m.slot_ids == RING_ORDER and m.version == 1 and m.spec is spec
    assert r.results["uav-5"].reason == "uav-5 is not one of the spec's UAVs"
    assert [e.type for e in r.events] == ["uav.join_failed"]


def test_join_errors_name_the_reason(
    manager: FormationManager, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    with pytest.raises(JoinError, match="already in mission 'm1'"):
        manager.join("m1", "uav-1")
    with pytest.raises(JoinError, match="has not reported a state"):
        manager.join("m1", "uav-8")
    registry.observe_state(make_state("uav-6", 900.0, 0.0, mode="tracking", mission_id="other", slot=0))
    registry.update()
    with pytest.raises(JoinError, match="busy: tracking mission 'other'"):
        manager.join("m1", "uav-6")
    registry.observe_state(make_state("uav-7", 900.0, 0.0))
    registry.update()
    with pytest.raises(JoinError, match="no position for uav-1, uav-2, uav-3, uav-4"):
        manager.join("m1", "uav-7")
    _fly(registry, make_state, m, {"uav-1": 10.0, "uav-3": 100.0, "uav-2": 190.0, "uav-4": 280.0})
    clock.advance(1.5)
    registry.update()
    with pytest.raises(JoinError, match="uav-7 is stale"):
        manager.join("m1", "uav-7")


def test_join_a_draft_adds_the_uav_to_the_spec(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    manager.create(load_preset("paper-4uav-chain"), "m1")
    registry.observe_state(make_state("uav-5", 800.0, 100.0))
    registry.update()
    r = manager.join("m1", "uav-5")
    assert [u.id for u in manager.get("m1").spec.uavs][-1] == "uav-5" and bus.sent == []
    assert [e.type for e in r.events] == ["uav.joined"]


# -- supervisor: registry transitions drive the manager -------------------------------------
def test_supervisor_turns_a_lost_uav_into_a_replan(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    inbox = BusInbox(bus, clock=clock)
    sup = FleetSupervisor(manager, inbox)
    m = _start(manager, clock, "paper-4uav-ring")
    for u in RING_ORDER:
        bus.inject_liveliness(u, True)
    step = sup.step()
    assert sorted(e.detail["uav_id"] for e in step.events if e.type == "uav.discovered") == sorted(RING_ORDER)
    during = []
    for _ in range(12):  # uav-4 never publishes; the others do at 10 Hz
        clock.advance(0.1)
        for u in RING_ORDER[:3]:
            plan = m.plan_of(u)
            bus.inject_state(
                make_state(u, *_pos(45.0), mode="tracking", mission_id="m1", slot=plan.slot if plan else 0)
            )
        during += sup.step().events
    assert [(e.type, e.detail["uav_id"], e.mission_id) for e in during] == [("uav.stale", "uav-4", "m1")]
    assert registry.get("uav-4").link == "stale"  # type: ignore[union-attr]
    bus.inject_liveliness("uav-4", False)
    step = sup.step()
    assert [e.type for e in step.events] == ["uav.lost", "mission.replanned"]
    assert step.events[0].detail["reason"] == "liveliness token deleted"
    assert m.slot_ids == ["uav-1", "uav-3", "uav-2"] and len(step.losses) == 1
    assert sup.step().events == []


# -- recovery -------------------------------------------------------------------------------
def test_recovery_does_not_reassign_uavs_already_flying_the_mission(
    bus: InMemoryBus, clock: ManualClock, make_state: StateFactory
) -> None:
    first = FormationManager(InMemoryBus(), FleetRegistry(clock=clock), clock=clock, sleep=lambda _: None)
    m = _start(first, clock, "paper-4uav-ring")
    # the ground station restarts: a new registry hears the fleet again
    registry = FleetRegistry(clock=clock)
    _fly(registry, make_state, m, {"uav-1": 10.0, "uav-3": 100.0})
    registry.observe_state(make_state("uav-2", *_pos(190.0)))  # its agent restarted: idle
    # uav-4: not heard yet
    registry.update()
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _: None)
    (r,) = manager.recover([m])
    assert manager.get("m1") is m
    assert {s.uav_id for s in bus.sent} == {"uav-2"}
    assert [c.op for c in bus.sent_to("uav-2")] == ["assign", "start"]
    cmd = _assign(bus, "uav-2")
    plan = m.plan_of("uav-2")
    assert plan is not None and (cmd.slot, cmd.neighbour_ids, cmd.t0_ns) == (plan.slot, plan.neighbour_ids, m.t0_ns)
    assert (cmd.gap_prev_rad, cmd.gap_next_rad) == (None, None)  # uav-4's bearing is unknown
    detail = r.events[0].detail
    assert (r.events[0].type, detail["flying"], detail["restarted"], detail["not_heard"]) == (
        "mission.recovered",
        ["uav-1", "uav-3"],
        ["uav-2"],
        ["uav-4"],
    )
    assert m.active == {"uav-1", "uav-3", "uav-2", "uav-4"}
    # uav-4 stays silent: the registry declares it lost, and the supervisor re-plans without it
    sup = FleetSupervisor(manager, BusInbox(bus, clock=clock))
    clock.advance(3.1)
    _fly(registry, make_state, m, {"uav-1": 40.0, "uav-3": 130.0})
    registry.observe_state(make_state("uav-2", *_pos(220.0), mode="tracking", mission_id="m1", slot=2))
    step = sup.step()
    assert "uav.lost" in [e.type for e in step.events]
    assert m.slot_ids == ["uav-1", "uav-3", "uav-2"]


def test_recovery_reassigns_a_uav_in_the_wrong_slot_and_replans_lost_ones(
    bus: InMemoryBus, clock: ManualClock, make_state: StateFactory
) -> None:
    first = FormationManager(InMemoryBus(), FleetRegistry(clock=clock), clock=clock, sleep=lambda _: None)
    m = _start(first, clock, "paper-4uav-chain")
    registry = FleetRegistry(clock=clock)
    _fly(registry, make_state, m, {"uav-1": 0.0, "uav-2": 90.0, "uav-3": 180.0})
    registry.observe_state(make_state("uav-3", *_pos(180.0), mode="tracking", mission_id="m1", slot=3))
    registry.observe_liveliness("uav-4", False)
    registry.update()
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _: None)
    (r,) = manager.recover([m])
    assert r.events[0].detail["lost"] == {"uav-4": "liveliness token deleted"}
    assert [c.op for c in bus.sent_to("uav-3")][:2] == ["assign", "start"]
    assert r.replan is not None and m.slot_ids == ["uav-1", "uav-2", "uav-3"]
    assert _assign(bus, "uav-3").neighbour_ids == () and _assign(bus, "uav-3").spacing_rad == pytest.approx(TWO_PI / 3)
    assert "uav-4" not in {s.uav_id for s in bus.sent}


def test_recover_takes_other_states_as_they_are(bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock) -> None:
    draft = Mission(id="d1", spec=load_preset("paper-4uav-chain"))
    done = Mission(id="c1", spec=load_preset("paper-4uav-chain"), state="completed")
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _: None)
    assert manager.recover([draft, done]) == []
    assert [x.id for x in manager.missions()] == ["d1", "c1"] and bus.sent == []
    with pytest.raises(ValueError, match="already managed"):
        manager.recover([draft])


def test_events_are_published_in_order_and_encodable(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    _start(manager, clock, "paper-4uav-ring")
    clock.advance(10.0)
    manager.on_lost("uav-3")
    manager.abort("m1")
    assert [e.type for e in bus.events] == ["mission.started", "uav.lost", "mission.replanned", "mission.aborted"]
    assert list(manager.events) == bus.events
    for e in bus.events:
        assert e.mission_id == "m1"
        encode(e)
    assert bus.events[1].t_s == pytest.approx((10.0 - 1.0) * 20.0)


def test_join_that_makes_the_spec_invalid_is_refused_and_changes_nothing(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    _fly(registry, make_state, m, {"uav-1": 10.0, "uav-3": 100.0, "uav-2": 190.0, "uav-4": 280.0})
    registry.observe_state(make_state("uav-5", 0.3, 0.2))  # where the spec's target starts (t = 0)
    registry.update()
    before, spec = len(bus.sent), m.spec
    with pytest.raises(JoinError, match="within 1 m of the target"):
        manager.join("m1", "uav-5")
    assert len(bus.sent) == before and m.spec is spec and m.slot_ids == RING_ORDER


# -- forget / remove (used by the API: DELETE /missions/{id}, release and return commands) ----
def test_forget_refuses_a_running_mission_and_drops_a_finished_one(
    manager: FormationManager, clock: ManualClock
) -> None:
    from server.formation.mission import MissionNotFound, MissionStateError

    _start(manager, clock, "paper-4uav-ring")
    with pytest.raises(MissionStateError, match="cannot delete mission 'm1': it is running"):
        manager.forget("m1")
    manager.abort("m1")
    manager.forget("m1")
    with pytest.raises(MissionNotFound):
        manager.get("m1")


def test_remove_replans_the_others_and_emits_the_reason(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    events: list[str] = []
    manager.on_event = lambda ev: events.append(ev.type)
    m = _start(manager, clock, "paper-4uav-ring")
    r = manager.remove("m1", "uav-3", "release commanded by ops")
    assert r.events[0].type == "uav.removed" and r.events[0].detail["reason"] == "release commanded by ops"
    assert r.replan is not None and r.replan.events[0].type == "mission.replanned"
    assert m.slot_ids == ["uav-1", "uav-2", "uav-4"]
    assert all(math.isclose(p.spacing_rad, TWO_PI / 3) for p in m.plans)
    assert "uav-3" not in m.active
    assert events[-2:] == ["uav.removed", "mission.replanned"]
    with pytest.raises(JoinError, match="uav-3 is not in mission"):
        manager.remove("m1", "uav-3", "again")


def test_a_uav_that_took_its_assignment_but_refused_start_is_released(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    """Otherwise it would wait, assigned, for a start that never comes (and refuse other missions)."""
    bus.behave("uav-2", Refuse("battery low"), op="start")
    manager.create(load_preset("paper-4uav-ring"), "m1")
    r = manager.start("m1", clock.wall_ns(), time_scale=20.0)
    m = manager.get("m1")
    assert m.state == "running" and "uav-2" not in m.slot_ids
    assert [c.op for c in bus.sent_to("uav-2")] == ["assign", "start", "abort"]
    assert r.replan is not None and r.replan.results["uav-2"].op == "abort"
    for u in ("uav-1", "uav-3", "uav-4"):
        assert "abort" not in [c.op for c in bus.sent_to(u)]


def test_event_details_with_numpy_numbers_are_published(manager: FormationManager, bus: InMemoryBus) -> None:
    """The live monitor computes with numpy: its float64 values must still encode on the wire."""
    import numpy as np

    from protocol import encode

    ev = manager.emit(
        "alert.raised", None, {"horizontal_m": np.float64(40.5), "ids": [np.int64(3)], "n": {"k": np.bool_(True)}}
    )
    assert ev.detail == {"horizontal_m": 40.5, "ids": [3], "n": {"k": True}}
    assert type(ev.detail["horizontal_m"]) is float
    encode(ev)  # raises EncodeError on numpy scalars
