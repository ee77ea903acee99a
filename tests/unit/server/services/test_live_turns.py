"""Live metrics in turns (server.services.live.LiveMetrics, ``uavs_per_tick``): which missions a tick
updates, that every running mission keeps metrics, and that a new or re-planned mission goes first."""

from __future__ import annotations

import math

import pytest

from protocol.mission import MissionSpec
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.services.live import LiveMetrics


def _spec(prefix: str, n: int) -> MissionSpec:
    a = [2 * math.pi * s / n for s in range(n)]
    uavs = [{"id": f"{prefix}-u{s}", "position_m": [500 * math.cos(a[s]), 500 * math.sin(a[s])]} for s in range(n)]
    return MissionSpec.model_validate({"architecture": "ring", "uavs": uavs, "ordering": "as_listed"})


def _fleet(sizes: list[int], uavs_per_tick: int) -> tuple[FormationManager, LiveMetrics, ManualClock, list[str]]:
    clock = ManualClock()
    bus = InMemoryBus()
    registry = FleetRegistry(clock=clock)
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _s: None)
    published: list[str] = []
    live = LiveMetrics(manager, registry, separation_horizontal_m=50.0, separation_vertical_m=30.0,
                       publish=lambda mid, _p: published.append(mid), uavs_per_tick=uavs_per_tick)  # fmt: skip
    for k, n in enumerate(sizes):
        manager.create(_spec(f"m{k}", n), f"m{k}")
        manager.start(f"m{k}", clock.wall_ns(), time_scale=1.0, lead_s=1.0)
    return manager, live, clock, published


def _tick(live: LiveMetrics, clock: ManualClock, published: list[str]) -> list[str]:
    published.clear()
    clock.advance(0.1)
    live.update(clock.wall_ns())
    return list(published)


def test_a_fleet_within_the_budget_has_every_mission_updated_every_tick() -> None:
    _, live, clock, published = _fleet([3, 3, 4], uavs_per_tick=10)
    for _ in range(3):
        assert _tick(live, clock, published) == ["m0", "m1", "m2"]


def test_a_larger_fleet_is_updated_in_turns_and_every_mission_keeps_its_last_metrics() -> None:
    _, live, clock, published = _fleet([4, 4, 4, 4, 4], uavs_per_tick=8)
    # those with no metrics yet first, within the budget too (a recovery of many missions is spread)
    seen: list[list[str]] = [_tick(live, clock, published) for _ in range(6)]
    assert seen == [["m0", "m1"], ["m2", "m3"], ["m4", "m0"], ["m1", "m2"], ["m3", "m4"], ["m0", "m1"]]
    assert sorted(live.latest) == ["m0", "m1", "m2", "m3", "m4"]
    # a mission not updated this tick keeps its metrics of an earlier one (their t_s says when)
    t_of = {m: live.of(m)["t_s"] for m in live.latest}  # type: ignore[index]
    assert t_of["m0"] == t_of["m1"] > t_of["m3"] == t_of["m4"] > t_of["m2"]


def test_a_mission_bigger_than_the_budget_is_still_updated_alone() -> None:
    _, live, clock, published = _fleet([6, 2], uavs_per_tick=3)
    _tick(live, clock, published)
    assert [_tick(live, clock, published) for _ in range(4)] == [["m1"], ["m0"], ["m1"], ["m0"]]


def test_a_replanned_mission_goes_first_and_a_finished_one_leaves() -> None:
    manager, live, clock, published = _fleet([4, 4, 4], uavs_per_tick=4)
    assert [_tick(live, clock, published) for _ in range(4)] == [["m0"], ["m1"], ["m2"], ["m0"]]
    manager.remove("m2", "m2-u1", "operator")  # re-planned: 3 UAVs, a new version
    assert _tick(live, clock, published)[0] == "m2"
    assert live.of("m2")["n_uavs"] == 3  # type: ignore[index]
    manager.abort("m1")
    for _ in range(3):
        _tick(live, clock, published)
    assert sorted(live.latest) == ["m0", "m2"]


def test_the_budget_must_be_positive() -> None:
    clock = ManualClock()
    registry = FleetRegistry(clock=clock)
    manager = FormationManager(InMemoryBus(), registry, clock=clock, sleep=lambda _s: None)
    with pytest.raises(ValueError, match="uavs_per_tick"):
        LiveMetrics(manager, registry, separation_horizontal_m=50.0, separation_vertical_m=30.0, uavs_per_tick=0)
