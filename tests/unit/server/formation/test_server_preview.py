"""The release preview is the re-plan's own formation, and changes nothing (server.formation.preview; CONTROL_SPEC §9).

Each test previews a removal, checks the mission and the bus are untouched, then makes the
removal for real (:meth:`FormationManager.remove`) and compares what the UAVs were sent with
what the preview said, for the paper's 4-UAV presets (seed §V.A).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from protocol import UavState
from protocol.presets import load_preset
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.mission import Mission, MissionStateError
from server.formation.preview import preview_removal
from sim_core.angles import TWO_PI
from sim_core.formation import graph_of

StateFactory = Callable[..., UavState]


@pytest.fixture
def manager(bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock) -> FormationManager:
    return FormationManager(bus, registry, clock=clock, sleep=lambda _s: None)


def _start(manager: FormationManager, clock: ManualClock, preset: str) -> Mission:
    manager.create(load_preset(preset), "m1")
    manager.start("m1", clock.wall_ns(), time_scale=20.0, lead_s=1.0)
    return manager.get("m1")


def _fly(registry: FleetRegistry, make_state: StateFactory, m: Mission, bearings_deg: dict[str, float]) -> None:
    """States of UAVs tracking ``m`` at these bearings on the 300 m circle around the origin."""
    for u, b in bearings_deg.items():
        x, y = 300.0 * math.cos(math.radians(b)), 300.0 * math.sin(math.radians(b))
        plan = m.plan_of(u)
        registry.observe_state(
            make_state(u, x, y, mode="tracking", mission_id=m.id, slot=plan.slot if plan else None,
                       bearing_rad=math.radians(b))
        )  # fmt: skip


def _snapshot(m: Mission) -> tuple[object, ...]:
    return (m.version, list(m.slot_ids), list(m.plans), m.spec, set(m.active), dict(m.removed), m.state)


def test_a_ring_preview_is_exactly_the_replan_that_follows_and_changes_nothing(
    manager: FormationManager, bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock, make_state: StateFactory
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    _fly(registry, make_state, m, {"uav-1": 10.0, "uav-3": 95.0, "uav-2": 185.0, "uav-4": 280.0})
    before, sent, events = _snapshot(m), len(bus.sent), len(bus.events)
    p = preview_removal(registry, m, ["uav-3"], clock.wall_ns())
    assert _snapshot(m) == before and len(bus.sent) == sent and len(bus.events) == events
    assert p.outcome == "replanned" and p.error is None and p.removed == ["uav-3"] and p.version == m.version
    f = p.formation
    assert f is not None and f.slot_ids == ["uav-1", "uav-2", "uav-4"]
    assert [q.neighbour_ids for q in f.plans] == [("uav-4", "uav-2"), ("uav-1", "uav-4"), ("uav-2", "uav-1")]
    assert all(q.spacing_rad == pytest.approx(TWO_PI / 3) for q in f.plans)
    # gaps from the current bearings: 10 -> 185 -> 280 -> 370 deg
    assert [math.degrees(q.gap_next_rad or 0.0) for q in f.plans] == pytest.approx([175.0, 95.0, 90.0])
    assert p.positions_m is not None
    got = [math.degrees(math.atan2(y, x)) % 360 for x, y in p.positions_m]
    assert got == pytest.approx([10.0, 185.0, 280.0])
    assert [math.hypot(*xy) for xy in p.positions_m] == pytest.approx([300.0] * 3)
    assert p.target_m == (0.0, 0.0)

    manager.remove("m1", "uav-3", "release commanded by ops")
    assert m.slot_ids == f.slot_ids and m.plans == f.plans and m.spec == f.spec
    for q in f.plans:
        cmd = bus.sent_to(q.uav_id, "assign")[-1]
        assert (cmd.slot, cmd.neighbour_ids, cmd.gap_prev_rad, cmd.gap_next_rad) == (
            q.slot, q.neighbour_ids, q.gap_prev_rad, q.gap_next_rad)  # fmt: skip


def test_a_chain_preview_relinks_the_followers_and_keeps_a_spanning_tree(
    manager: FormationManager, registry: FleetRegistry, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-chain")
    p = preview_removal(registry, m, ["uav-2", "uav-2"], clock.wall_ns())  # a repeated id counts once
    f = p.formation
    assert p.removed == ["uav-2"] and f is not None and f.slot_ids == ["uav-1", "uav-3", "uav-4"]
    assert [q.neighbour_ids for q in f.plans] == [("uav-3",), ("uav-4",), ()]
    assert graph_of("chain", f.slot_ids).has_spanning_tree()
    assert p.positions_m is None  # no UAV has reported a state: no current positions
    manager.on_lost("uav-2")
    assert m.plans == f.plans


def test_releasing_every_uav_previews_an_abort(
    manager: FormationManager, registry: FleetRegistry, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    p = preview_removal(registry, m, list(m.slot_ids), clock.wall_ns())
    assert p.outcome == "aborted" and p.formation is None and m.state == "running"


def test_a_uav_outside_the_formation_or_a_mission_not_running_is_refused(
    manager: FormationManager, registry: FleetRegistry, clock: ManualClock
) -> None:
    m = _start(manager, clock, "paper-4uav-ring")
    with pytest.raises(ValueError, match="uav_ids: uav-9 is not in the formation of mission 'm1'"):
        preview_removal(registry, m, ["uav-1", "uav-9"], clock.wall_ns())
    draft = manager.create(load_preset("paper-4uav-ring"), "m2")
    with pytest.raises(MissionStateError, match="it is draft"):
        preview_removal(registry, draft, ["uav-1"], clock.wall_ns())
