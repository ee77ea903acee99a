"""Ring gap refresh once a UAV hears its new neighbours (server.formation.regap; CONTROL_SPEC §9.2)."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import pytest

from protocol import Command, CommandReply, UavState
from protocol.presets import load_preset
from server.bus.base import BusError
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.mission import Mission
from server.formation.regap import GapRefreshWatch
from server.formation.supervisor import FleetSupervisor

StateFactory = Callable[..., UavState]
"""The ``make_state`` fixture (conftest)."""

BEARINGS_DEG = {"uav-1": 0.0, "uav-3": 90.0, "uav-2": 180.0}
"""Survivors of the 4-ring (slots uav-1, uav-3, uav-2, uav-4) after uav-4 is lost: a 180 deg hole."""


@pytest.fixture
def manager(bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock) -> FormationManager:
    return FormationManager(bus, registry, clock=clock, sleep=lambda _: None)


def _report(
    registry: FleetRegistry,
    make_state: StateFactory,
    clock: ManualClock,
    m: Mission,
    *,
    degraded: bool = False,
    stamp_ns: int | None = None,
) -> None:
    """Every survivor publishes one state (its bearing on the 300 m circle, its current slot)."""
    for u, b in BEARINGS_DEG.items():
        plan = m.plan_of(u)
        rad = math.radians(b)
        registry.observe_state(
            make_state(
                u,
                300.0 * math.cos(rad),
                300.0 * math.sin(rad),
                mode="tracking",
                mission_id=m.id,
                slot=plan.slot if plan else None,
                degraded=degraded,
                range_m=300.0,
                bearing_rad=rad,
                stamp_ns=clock.wall_ns() if stamp_ns is None else stamp_ns,
            )
        )


def _lose_uav4(manager: FormationManager, clock: ManualClock) -> Mission:
    manager.create(load_preset("paper-4uav-ring"), "m1")
    manager.start("m1", clock.wall_ns())
    assert manager.gap_refresh is not None
    manager.gap_refresh.due(manager.registry, {}, clock.monotonic_s())  # forget the start's watches
    clock.advance(0.1)
    manager.on_lost("uav-4")
    return manager.get("m1")


def test_a_ring_loss_watches_the_uavs_that_got_a_new_neighbour(manager: FormationManager, clock: ManualClock) -> None:
    m = _lose_uav4(manager, clock)
    assert m.slot_ids == ["uav-1", "uav-3", "uav-2"]
    assert manager.gap_refresh is not None
    # uav-1: (uav-4, uav-3) -> (uav-2, uav-3); uav-2: (uav-3, uav-4) -> (uav-3, uav-1); uav-3 keeps (uav-1, uav-2)
    assert [(p.uav_id, p.slot, p.version) for p in manager.gap_refresh.pending()] == [("uav-1", 0, 2), ("uav-2", 2, 2)]


def test_refresh_is_sent_after_two_undegraded_states_newer_than_the_ack(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _lose_uav4(manager, clock)
    before = len(bus.sent)
    _report(registry, make_state, clock, m, stamp_ns=clock.wall_ns() - 1)  # published before the ack
    clock.advance(0.1)
    assert manager.poll() == []
    _report(registry, make_state, clock, m, degraded=True)  # a new neighbour not heard yet
    clock.advance(0.1)
    assert manager.poll() == []
    _report(registry, make_state, clock, m)  # first state hearing both neighbours
    assert manager.poll() == []
    clock.advance(0.1)
    _report(registry, make_state, clock, m)
    assert manager.poll() == []  # due: sent on the dispatcher, its results come with a later poll
    assert manager.replanner.settle(10.0) and len(bus.sent) - before == 2
    (r,) = manager.poll()
    assert set(r.results) == {"uav-1", "uav-2"} and manager.replanner.in_flight() == 0
    for u, (slot, nbs, gp, gn) in {
        "uav-1": (0, ("uav-2", "uav-3"), 180.0, 90.0),
        "uav-2": (2, ("uav-3", "uav-1"), 90.0, 180.0),
    }.items():
        first, again = bus.sent_to(u, "assign")[-2:]
        assert (again.slot, again.neighbour_ids, again.spacing_rad) == (slot, nbs, first.spacing_rad)
        assert again.command_id != first.command_id and again.control == first.control and again.t0_ns == first.t0_ns
        assert (math.degrees(again.gap_prev_rad or 0.0), math.degrees(again.gap_next_rad or 0.0)) == pytest.approx(
            (gp, gn)
        )
    assert m.version == 2 and [e.type for e in r.events] == ["mission.gaps_refreshed"]
    assert manager.gap_refresh is not None and len(manager.gap_refresh) == 0
    clock.advance(0.1)
    _report(registry, make_state, clock, m)
    assert manager.poll() == []  # once


def test_a_uav_that_never_hears_its_neighbours_is_dropped_after_the_timeout(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _lose_uav4(manager, clock)
    before = len(bus.sent)
    for _ in range(60):
        clock.advance(0.1)
        _report(registry, make_state, clock, m, degraded=True)
        assert manager.poll() == []
    assert manager.gap_refresh is not None and len(manager.gap_refresh) == 0
    assert len(bus.sent) == before


def test_a_new_plan_supersedes_earlier_watches(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _lose_uav4(manager, clock)
    # version 3: uav-1 and uav-3 form a 2-ring; neither gets a neighbour it did not have, and the
    # assigns of version 3 reset their gaps while that neighbour is heard
    manager.on_lost("uav-2")
    before = len(bus.sent)
    for _ in range(2):
        clock.advance(0.1)
        _report(registry, make_state, clock, m)
    assert manager.poll() == []
    assert manager.gap_refresh is not None and len(manager.gap_refresh) == 0 and len(bus.sent) == before


def test_start_of_a_ring_watches_every_uav_and_a_chain_none(manager: FormationManager, clock: ManualClock) -> None:
    manager.create(load_preset("paper-4uav-ring"), "ring")
    manager.start("ring", clock.wall_ns())
    assert manager.gap_refresh is not None
    assert {p.uav_id for p in manager.gap_refresh.pending()} == {"uav-1", "uav-2", "uav-3", "uav-4"}
    manager.create(load_preset("paper-4uav-chain"), "chain")
    manager.start("chain", clock.wall_ns())
    manager.on_lost("uav-9")
    assert {p.mission_id for p in manager.gap_refresh.pending()} == {"ring"}


def test_refresh_can_be_turned_off(bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock) -> None:
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _: None, gap_refresh_timeout_s=None)
    manager.create(load_preset("paper-4uav-ring"), "m1")
    manager.start("m1", clock.wall_ns())
    assert manager.gap_refresh is None and manager.poll() == []


def test_the_supervisor_step_sends_due_refreshes(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    sup = FleetSupervisor(manager, BusInbox(bus, clock=clock))
    m = _lose_uav4(manager, clock)
    for _ in range(2):
        clock.advance(0.1)
        for u, b in BEARINGS_DEG.items():
            plan = m.plan_of(u)
            rad = math.radians(b)
            bus.inject_state(
                make_state(
                    u, 300 * math.cos(rad), 300 * math.sin(rad), mode="tracking", mission_id="m1",
                    slot=plan.slot if plan else None, bearing_rad=rad, range_m=300.0, stamp_ns=clock.wall_ns(),
                )
            )  # fmt: skip
        step = sup.step()
    assert step.refreshes == [] and manager.replanner.in_flight() == 1  # sent, not waited for
    assert manager.replanner.settle(10.0)
    step = sup.step()
    assert [r.mission.id for r in step.refreshes if r.mission] == ["m1"]
    assert "mission.gaps_refreshed" in [e.type for e in step.events]


def test_watch_validates_its_timeout() -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        GapRefreshWatch(timeout_s=0.0)


class SlowHostBus(InMemoryBus):
    """An agent host that, once :attr:`armed`, sits on the next assign to ``slow`` until released."""

    def __init__(self, slow: str) -> None:
        super().__init__()
        self.slow = slow
        self.armed = False
        self.entered = threading.Event()
        self.release = threading.Event()

    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        if self.armed and uav_id == self.slow and command.op == "assign":
            self.armed = False
            self.entered.set()
            assert self.release.wait(30.0), "the test never released the slow host"
        return super().send_command(uav_id, command, timeout_s)


def _refresh_due_to_a_slow_uav1(
    manager: FormationManager, bus: SlowHostBus, registry: FleetRegistry, make_state: StateFactory, clock: ManualClock
) -> Mission:
    """uav-4 lost, the survivors heard twice: the next poll sends the refresh that uav-1's host sits on."""
    m = _lose_uav4(manager, clock)
    clock.advance(0.1)
    _report(registry, make_state, clock, m)
    assert manager.poll() == []  # the first state hearing both neighbours
    clock.advance(0.1)
    _report(registry, make_state, clock, m)
    bus.armed = True
    return m


def test_a_slow_host_does_not_hold_up_the_manager_and_its_answer_comes_later(
    registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    bus = SlowHostBus("uav-1")
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _: None)
    try:
        _refresh_due_to_a_slow_uav1(manager, bus, registry, make_state, clock)
        assert manager.poll() == []  # returns while uav-1's host sits on the refresh
        assert bus.entered.wait(10.0) and manager.replanner.in_flight() == 1
        for _ in range(3):  # the manager ticks on: nothing is waited for
            assert manager.poll() == [] and not manager.replanner.settle(0.0)
        bus.release.set()
        assert manager.replanner.settle(10.0)
        (r,) = manager.poll()
        assert set(r.results) == {"uav-1", "uav-2"} and all(x.ok for x in r.results.values())
        assert [e.type for e in r.events] == ["mission.gaps_refreshed"]
    finally:
        bus.release.set()
        manager.close()


def test_a_refresh_overtaken_by_a_replan_is_sent_first_or_not_at_all_and_is_dropped(
    registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    bus = SlowHostBus("uav-1")
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _: None)
    try:
        m = _refresh_due_to_a_slow_uav1(manager, bus, registry, make_state, clock)
        assert manager.poll() == [] and bus.entered.wait(10.0)
        # uav-2 is lost while uav-1's refresh (plan version 2) is on its way: the re-plan (version 3)
        # must reach uav-1 after it, never before (agents do not compare plan versions)
        replanned = threading.Thread(target=manager.on_lost, args=("uav-2",))
        replanned.start()
        replanned.join(0.5)
        assert replanned.is_alive()  # it waits for uav-1's command in flight, not in front of it
        bus.release.set()
        replanned.join(10.0)
        assert not replanned.is_alive() and m.version == 3
        assigns = bus.sent_to("uav-1", "assign")
        assert ".v2." in assigns[-2].command_id and ".v3." in assigns[-1].command_id
        assert manager.replanner.settle(10.0)
        assert manager.poll() == []  # the version-2 refresh is not the mission's plan any more
        assert [p.uav_id for p in m.plans] == m.slot_ids == ["uav-1", "uav-3"]
    finally:
        bus.release.set()
        manager.close()
