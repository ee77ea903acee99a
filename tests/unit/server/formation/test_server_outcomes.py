"""The manager's typed outcomes (server.formation.outcomes) and its Replanner (server.formation.replan).

A start or a join that sent its commands and did not happen carries a ``refusal`` with the
reason and the per-UAV results its failure event reported, so callers never look for an event
type to judge success. Over the in-memory bus, paper-4uav-ring (ccw slots uav-1, uav-3, uav-2, uav-4).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from protocol import UavState
from protocol.presets import load_preset
from server.bus.memory_bus import Ack, InMemoryBus, Refuse, Silent
from server.clock import ManualClock
from server.fleet.commands import CommandPolicy
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.outcomes import Refusal, reason_of, why
from server.formation.replan import Replanner, current_bearing_rad, differs, spec_for
from sim_core.angles import TWO_PI
from sim_core.formation import SlotPlan

StateFactory = Callable[..., UavState]
RING_ORDER = ["uav-1", "uav-3", "uav-2", "uav-4"]


@pytest.fixture
def manager(bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock) -> FormationManager:
    return FormationManager(
        bus, registry, clock=clock, policy=CommandPolicy(timeout_s=0.01, attempts=2), sleep=_no_sleep
    )


def _no_sleep(_s: float) -> None:
    """Retries follow at once (the policy's delay is not waited)."""


def _pos(bearing_deg: float, radius_m: float = 300.0) -> tuple[float, float]:
    b = math.radians(bearing_deg)
    return radius_m * math.cos(b), radius_m * math.sin(b)


def test_a_start_no_uav_acked_is_refused_with_every_result(manager: FormationManager, bus: InMemoryBus) -> None:
    for u in RING_ORDER:
        bus.behave(u, Silent())
    manager.create(load_preset("paper-4uav-ring"), "m1")
    r = manager.start("m1", 1_000, time_scale=10.0)
    assert r.refusal == Refusal("no UAV acked its assignment", r.results)
    assert {u: (x.op, x.outcome, x.attempts) for u, x in r.results.items()} == {
        u: ("assign", "no_reply", 2) for u in RING_ORDER
    }
    assert manager.get("m1").state == "draft"
    assert [e.type for e in r.events] == ["mission.start_failed"]
    assert r.events[0].detail["reason"] == r.refusal.reason


def test_a_start_no_uav_acked_start_is_refused_and_the_mission_stays_assigned(
    manager: FormationManager, bus: InMemoryBus
) -> None:
    for u in RING_ORDER:
        bus.behave(u, Refuse("low battery"), op="start")
    manager.create(load_preset("paper-4uav-ring"), "m1")
    r = manager.start("m1", 1_000)
    assert r.refusal is not None and r.refusal.reason == "no UAV acked start"
    assert {u: (x.op, x.outcome, x.reason) for u, x in r.refusal.results.items()} == {
        u: ("start", "refused", "low battery") for u in RING_ORDER
    }
    assert manager.get("m1").state == "assigned"


def test_a_start_one_uav_took_is_not_refused(manager: FormationManager, bus: InMemoryBus) -> None:
    for u in ["uav-3", "uav-2", "uav-4"]:
        bus.behave(u, Refuse("busy"), op="start")
    manager.create(load_preset("paper-4uav-ring"), "m1")
    r = manager.start("m1", 1_000)
    assert r.refusal is None and manager.get("m1").state == "running" and manager.get("m1").active == {"uav-1"}
    assert r.replan is not None and r.replan.refusal is None


def _running_with_newcomer(manager: FormationManager, registry: FleetRegistry, make_state: StateFactory) -> None:
    manager.create(load_preset("paper-4uav-ring"), "m1")
    manager.start("m1", 1_000)
    m = manager.get("m1")
    for u, b in {"uav-1": 10.0, "uav-3": 100.0, "uav-2": 190.0, "uav-4": 280.0}.items():
        plan = m.plan_of(u)
        registry.observe_state(
            make_state(u, *_pos(b), mode="tracking", mission_id="m1", slot=plan.slot if plan else None,
                       bearing_rad=math.radians(b))
        )  # fmt: skip
    registry.observe_state(make_state("uav-5", *_pos(150.0)))
    registry.update()


def test_a_join_the_newcomer_did_not_take_is_refused_with_its_result(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    _running_with_newcomer(manager, registry, make_state)
    bus.behave("uav-5", Refuse("not one of the spec's UAVs"))
    r = manager.join("m1", "uav-5")
    assert r.refusal is not None
    assert r.refusal.reason == "assign refused: not one of the spec's UAVs" == why(r.results["uav-5"])
    assert list(r.refusal.results) == ["uav-5"] and r.refusal.results["uav-5"].outcome == "refused"
    assert manager.get("m1").slot_ids == RING_ORDER


def test_a_join_whose_start_was_not_acked_is_refused_without_results(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    _running_with_newcomer(manager, registry, make_state)
    bus.behave("uav-5", Ack(), op="assign")
    bus.behave("uav-5", Refuse("no fuel"), op="start")
    r = manager.join("m1", "uav-5")
    assert r.refusal == Refusal("start refused: no fuel", {})  # as its uav.join_failed event: no results
    assert [e.type for e in r.all_events()] == ["mission.replanned", "uav.join_failed", "mission.replanned"]
    assert manager.get("m1").slot_ids == RING_ORDER and "uav-5" in manager.get("m1").removed


def test_a_successful_join_is_not_refused(
    manager: FormationManager, registry: FleetRegistry, make_state: StateFactory
) -> None:
    _running_with_newcomer(manager, registry, make_state)
    r = manager.join("m1", "uav-5")
    assert r.refusal is None and manager.get("m1").slot_ids == ["uav-1", "uav-3", "uav-5", "uav-2", "uav-4"]


def test_the_replanner_closes_the_ring_over_a_lost_uav(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    _running_with_newcomer(manager, registry, make_state)
    assert isinstance(manager.replanner, Replanner) and manager.replanner.watch is manager.gap_refresh
    m = manager.get("m1")
    before = len(bus.sent)
    r = manager.inline(
        manager.replanner.replan(m, ["uav-1", "uav-2", "uav-4"], removed={"uav-3": "lost"}, reason="uav-3 lost")
    )
    assert m.slot_ids == ["uav-1", "uav-2", "uav-4"] and m.version == 2 and m.removed == {"uav-3": "lost"}
    assert {s.uav_id for s in bus.sent[before:]} == {"uav-1", "uav-2", "uav-4"}  # every spacing changed
    assert r.events[0].detail["spacing_deg"] == pytest.approx(120.0)
    assert [p.spacing_rad for p in m.plans] == pytest.approx([TWO_PI / 3] * 3)


def test_the_replanner_aborts_a_mission_left_without_uavs(
    manager: FormationManager, registry: FleetRegistry, make_state: StateFactory
) -> None:
    _running_with_newcomer(manager, registry, make_state)
    m = manager.get("m1")
    r = manager.inline(manager.replanner.replan(m, [], removed=dict.fromkeys(RING_ORDER, "lost"), reason="all lost"))
    assert m.state == "aborted" and m.slot_ids == [] and m.active == set()
    assert r.events[0].detail["reason"] == "no UAV left (all lost)"


def test_bearings_come_from_the_last_state_of_the_mission_or_the_target(
    manager: FormationManager, registry: FleetRegistry, make_state: StateFactory
) -> None:
    _running_with_newcomer(manager, registry, make_state)
    m = manager.get("m1")
    assert current_bearing_rad(registry, "uav-3", m, target_t_s=0.0) == pytest.approx(math.radians(100.0))
    assert current_bearing_rad(registry, "uav-5", m, target_t_s=0.0) == pytest.approx(math.radians(150.0))
    assert current_bearing_rad(registry, "uav-9", m, target_t_s=0.0) is None


def test_differs_spec_for_and_reason_of() -> None:
    a = SlotPlan("u", 0, ("v",), 1.0, None, None)
    assert not differs(a, SlotPlan("u", 0, ("v",), 1.0, 0.3, 0.4))  # gaps alone need no new assignment
    assert differs(a, SlotPlan("u", 1, ("v",), 1.0, None, None)) and differs(None, a)
    spec = load_preset("paper-4uav-ring")
    three = spec_for(spec, spec.uavs[:3], ["uav-1", "uav-2", "uav-3"])
    assert [u.id for u in three.uavs] == ["uav-1", "uav-2", "uav-3"] and three.ordering == "as_listed"
    with pytest.raises(ValueError) as err:
        spec_for(spec, [], None)
    assert reason_of(err.value).startswith("uavs")
