"""Ring gap refresh once a UAV hears its new neighbours (server.formation.regap; CONTROL_SPEC §9.2)."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from protocol import UavState
from protocol.presets import load_preset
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
    (r,) = manager.poll()
    assert len(bus.sent) - before == 2 and set(r.results) == {"uav-1", "uav-2"}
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
    assert [r.mission.id for r in step.refreshes if r.mission] == ["m1"]
    assert "mission.gaps_refreshed" in [e.type for e in step.events]


def test_watch_validates_its_timeout() -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        GapRefreshWatch(timeout_s=0.0)
