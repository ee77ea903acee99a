"""Mission lifecycle draft -> assigned -> running -> completed | aborted, and its errors."""

from __future__ import annotations

import pytest

from protocol import ID_PATTERN
from protocol.presets import load_preset
from server.bus.memory_bus import Ack, InMemoryBus, Silent
from server.clock import ManualClock
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.mission import Mission, MissionNotFound, MissionStateError


@pytest.fixture
def manager(bus: InMemoryBus, registry: FleetRegistry, clock: ManualClock) -> FormationManager:
    return FormationManager(bus, registry, clock=clock, sleep=lambda _: None)


def _running(manager: FormationManager, clock: ManualClock, mission_id: str = "m1") -> Mission:
    manager.create(load_preset("paper-4uav-ring"), mission_id)
    manager.start(mission_id, clock.wall_ns())
    return manager.get(mission_id)


def test_create_is_draft_with_a_valid_id(manager: FormationManager) -> None:
    m = manager.create(load_preset("paper-4uav-chain"))
    assert m.state == "draft" and ID_PATTERN.fullmatch(m.id)
    assert (m.slot_ids, m.plans, m.t0_ns, m.version, m.active) == ([], [], None, 0, set())
    assert manager.get(m.id) is m and manager.missions() == [m]


def test_create_rejects_duplicate_and_invalid_ids(manager: FormationManager) -> None:
    manager.create(load_preset("paper-4uav-chain"), "m1")
    with pytest.raises(ValueError, match="already exists"):
        manager.create(load_preset("paper-4uav-chain"), "m1")
    with pytest.raises(ValueError, match="lowercase"):
        manager.create(load_preset("paper-4uav-chain"), "M1")


def test_unknown_mission(manager: FormationManager) -> None:
    with pytest.raises(MissionNotFound, match="no mission 'nope'"):
        manager.start("nope", 0)
    with pytest.raises(LookupError):
        manager.abort("nope")


def test_draft_cannot_complete_or_join_unknown(manager: FormationManager, bus: InMemoryBus) -> None:
    manager.create(load_preset("paper-4uav-chain"), "m1")
    with pytest.raises(MissionStateError, match="cannot complete mission 'm1': it is draft") as e:
        manager.complete("m1")
    assert isinstance(e.value, ValueError)
    assert (e.value.state, e.value.action, e.value.allowed) == ("draft", "complete", ("running",))
    with pytest.raises(MissionStateError, match="it is draft"):
        manager.reconcile("m1")
    assert bus.sent == []


def test_start_goes_to_running_and_cannot_start_again(manager: FormationManager, clock: ManualClock) -> None:
    m = _running(manager, clock)
    assert m.state == "running" and m.version == 1
    with pytest.raises(MissionStateError, match="cannot start mission 'm1': it is running"):
        manager.start("m1", clock.wall_ns())


def test_start_with_no_assign_ack_stays_draft_and_may_be_retried(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    manager.create(load_preset("paper-4uav-chain"), "m1")
    for u in ("uav-1", "uav-2", "uav-3", "uav-4"):
        bus.behave(u, Silent())
    r = manager.start("m1", clock.wall_ns())
    assert r.mission is not None and r.mission.state == "draft"
    assert [e.type for e in r.events] == ["mission.start_failed"]
    assert {x.outcome for x in r.results.values()} == {"no_reply"}
    for u in ("uav-1", "uav-2", "uav-3", "uav-4"):
        bus.behave(u, Ack())  # the fleet answers now
    again = manager.start("m1", clock.wall_ns())
    assert manager.get("m1").state == "running" and manager.get("m1").version == 2
    assert {x.outcome for x in again.results.values()} == {"ok"}


def test_start_with_assign_acks_but_no_start_ack_is_assigned(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    manager.create(load_preset("paper-4uav-chain"), "m1")
    for u in ("uav-1", "uav-2", "uav-3", "uav-4"):
        bus.behave(u, Silent(), op="start")
    r = manager.start("m1", clock.wall_ns())
    m = manager.get("m1")
    assert m.state == "assigned" and m.active == set()
    assert [e.type for e in r.events] == ["mission.start_failed"]
    assert {x.op for x in r.results.values()} == {"start"}


def test_complete_releases_and_is_final(manager: FormationManager, bus: InMemoryBus, clock: ManualClock) -> None:
    m = _running(manager, clock)
    r = manager.complete("m1")
    assert m.state == "completed" and m.active == set()
    assert set(r.results) == set(m.slot_ids) and {x.op for x in r.results.values()} == {"release"}
    assert [e.type for e in r.events] == ["mission.completed"]
    for action, call in (
        ("abort", lambda: manager.abort("m1")),
        ("start", lambda: manager.start("m1", 0)),
        ("join", lambda: manager.join("m1", "uav-9")),
        ("complete", lambda: manager.complete("m1")),
    ):
        with pytest.raises(MissionStateError, match=f"cannot {action} mission 'm1': it is completed"):
            call()


def test_abort_running_sends_abort_to_every_uav_and_reports_each(
    manager: FormationManager, bus: InMemoryBus, clock: ManualClock
) -> None:
    m = _running(manager, clock)
    bus.behave("uav-2", Silent(), op="abort")
    r = manager.abort("m1", reason="operator pressed abort")
    assert m.state == "aborted"
    assert {u: x.outcome for u, x in r.results.items()} == {
        "uav-1": "ok",
        "uav-3": "ok",
        "uav-2": "no_reply",
        "uav-4": "ok",
    }
    assert all(c.mission_id == "m1" for u in m.slot_ids for c in bus.sent_to(u, "abort"))
    (ev,) = r.events
    assert ev.type == "mission.aborted" and ev.detail["reason"] == "operator pressed abort"
    assert ev.detail["results"]["uav-2"]["outcome"] == "no_reply"
    with pytest.raises(MissionStateError, match="it is aborted"):
        manager.abort("m1")


def test_abort_a_draft_sends_nothing(manager: FormationManager, bus: InMemoryBus) -> None:
    manager.create(load_preset("paper-4uav-chain"), "m1")
    r = manager.abort("m1")
    assert manager.get("m1").state == "aborted" and r.results == {} and bus.sent == []


def test_mission_time_follows_design_7(manager: FormationManager, clock: ManualClock) -> None:
    manager.create(load_preset("paper-4uav-chain"), "m1")
    now = clock.wall_ns()
    manager.start("m1", now, time_scale=20.0, lead_s=1.5)
    m = manager.get("m1")
    assert m.t0_ns == now + 1_500_000_000 and m.time_scale == 20.0
    assert m.mission_time_s(now) == pytest.approx(-30.0)
    assert m.mission_time_s(now + 2_500_000_000) == pytest.approx(20.0)
    manager.create(load_preset("paper-4uav-chain"), "m2")
    with pytest.raises(ValueError, match="time_scale"):
        manager.start("m2", now, time_scale=0.0)
    with pytest.raises(ValueError, match="lead_s"):
        manager.start("m2", now, lead_s=-1.0)
    assert manager.get("m2").state == "draft"
