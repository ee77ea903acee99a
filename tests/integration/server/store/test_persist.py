"""Missions persisted by the ground station and loaded back after a restart, on SQLite and PostgreSQL.

The formation manager runs over the in-memory bus (scripted acks); the store is real.
"""

from __future__ import annotations

import math

from sqlalchemy import Engine

from protocol.presets import load_preset
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.persist import MissionPersister
from server.store import repo

RING_ORDER = ["uav-1", "uav-3", "uav-2", "uav-4"]


def _manager(clock: ManualClock) -> tuple[FormationManager, InMemoryBus, FleetRegistry]:
    bus = InMemoryBus()
    registry = FleetRegistry(clock=clock)
    return FormationManager(bus, registry, clock=clock, sleep=lambda s: None), bus, registry


def test_a_running_mission_round_trips_through_the_store(engine: Engine) -> None:
    clock = ManualClock()
    manager, _, _ = _manager(clock)
    persister = MissionPersister(engine)
    m = manager.create(load_preset("paper-4uav-ring"), "m-ring", target_id="target-2")
    persister.create(m)
    manager.start("m-ring", clock.wall_ns(), time_scale=20.0, lead_s=1.0)
    assert persister.sync(manager.missions()) == ["m-ring"]
    assert persister.sync(manager.missions()) == []  # nothing changed: nothing written

    with engine.connect() as conn:
        rec = repo.get_mission(conn, "m-ring")
        rows = repo.list_mission_uavs(conn, "m-ring")
    assert rec is not None and rec.state == "running" and rec.t0_ns == m.t0_ns and rec.time_scale == 20.0
    assert [r.uav_id for r in rows] == RING_ORDER
    assert all(r.active for r in rows)
    assert rows[0].neighbour_ids == ("uav-4", "uav-3")
    assert math.isclose(rows[0].spacing_rad, math.pi / 2)

    loaded = MissionPersister(engine).load_all()
    assert len(loaded) == 1
    back = loaded[0]
    assert (back.id, back.state, back.target_id, back.t0_ns, back.time_scale) == (
        "m-ring", "running", "target-2", m.t0_ns, 20.0,
    )  # fmt: skip
    assert back.slot_ids == m.slot_ids
    assert back.plans == m.plans
    assert back.active == m.active
    assert back.spec == m.spec


def test_a_replan_after_a_loss_is_persisted_with_the_remaining_spec(engine: Engine) -> None:
    clock = ManualClock()
    manager, _, _ = _manager(clock)
    persister = MissionPersister(engine)
    m = manager.create(load_preset("paper-4uav-chain"), "m-chain")
    persister.create(m)
    manager.start("m-chain", clock.wall_ns(), time_scale=20.0)
    persister.sync(manager.missions())
    manager.on_lost("uav-2", "liveliness token deleted")
    assert persister.sync(manager.missions()) == ["m-chain"]
    back = MissionPersister(engine).load_all()[0]
    assert back.slot_ids == ["uav-1", "uav-3", "uav-4"]
    assert [u.id for u in back.spec.uavs] == ["uav-1", "uav-3", "uav-4"]
    assert all(math.isclose(p.spacing_rad, 2 * math.pi / 3) for p in back.plans)
    assert back.active == {"uav-1", "uav-3", "uav-4"}


def test_recovery_from_the_store_does_not_reassign_uavs_that_fly_the_mission(
    engine: Engine, make_state: object
) -> None:
    clock = ManualClock()
    manager, _, _ = _manager(clock)
    persister = MissionPersister(engine)
    m = manager.create(load_preset("paper-4uav-ring"), "m-ring")
    persister.create(m)
    manager.start("m-ring", clock.wall_ns(), time_scale=20.0)
    persister.sync(manager.missions())

    # a new ground station: new manager, fleet heard flying the mission in its slots
    manager2, bus2, registry2 = _manager(clock)
    for p in m.plans:
        registry2.observe_state(
            make_state(p.uav_id, 300.0, 0.0, mode="tracking", mission_id="m-ring", slot=p.slot)  # type: ignore[operator]
        )
    missions = MissionPersister(engine).load_all()
    results = manager2.recover(missions)
    assert len(results) == 1
    assert results[0].results == {}
    assert bus2.sent == []
    ev = results[0].events[0]
    assert ev.type == "mission.recovered" and sorted(ev.detail["flying"]) == sorted(RING_ORDER)


def test_draft_missions_and_deletes(engine: Engine) -> None:
    clock = ManualClock()
    manager, _, _ = _manager(clock)
    persister = MissionPersister(engine)
    for i in range(3):
        persister.create(manager.create(load_preset("single-uav-800"), f"m-{i}"))
    manager.forget("m-1")
    persister.delete("m-1")
    assert [m.id for m in MissionPersister(engine).load_all()] == ["m-0", "m-2"]
    assert all(m.state == "draft" and m.slot_ids == [] for m in MissionPersister(engine).load_all())


def test_a_sync_that_fails_leaves_that_mission_and_the_rest_to_the_next_one(engine: Engine) -> None:
    """The first mission's write fails: sync raises, and the next sync writes both (none was taken as
    written without being written)."""
    from server.formation.persist import MissionSnapshot

    class FailsOnce(MissionPersister):
        failed = False

        def _write(self, m: MissionSnapshot) -> None:
            if not self.failed:
                self.failed = True
                raise RuntimeError("database is locked")
            super()._write(m)

    manager, _, _ = _manager(ManualClock())
    persister = FailsOnce(engine)
    for mid in ("m-a", "m-b"):
        manager.create(load_preset("single-uav-800"), mid)
    try:
        persister.sync(manager.missions())
        raise AssertionError("the failed write was not raised")
    except RuntimeError:
        pass
    assert sorted(persister.sync(manager.missions())) == ["m-a", "m-b"]
    with engine.connect() as conn:
        assert {r.id for r in repo.list_missions(conn, limit=10, offset=0)} == {"m-a", "m-b"}
