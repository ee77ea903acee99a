"""The application services (server.services) over the in-memory bus and a real SQLite file.

Each test wires the services as the station does (:func:`server.services.build_services`): a
formation manager on the in-memory bus, a real :class:`ManagerWorker` thread (no tick), a
migrated SQLite store, an :class:`EventLog` whose fan-out is captured. Scenario: paper-4uav-ring
(ccw slots uav-1, uav-3, uav-2, uav-4).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import sqlite3
import threading
from collections.abc import Callable, Coroutine, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import pytest
from sqlalchemy import Engine

from protocol import UavState
from protocol.presets import load_preset
from server.bus.memory_bus import InMemoryBus, Refuse, Silent
from server.clock import ManualClock
from server.fleet.commands import CommandPolicy
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.mission import Mission
from server.formation.persist import MissionPersister, MissionSnapshot
from server.formation.worker import ManagerWorker
from server.hub import messages as wm
from server.services import Services, build_services
from server.services import errors as se
from server.services.events import EventLog, EventOut
from server.store import EventRecord, UavSeen, make_engine, repo, upgrade, writes

T = TypeVar("T")
StateFactory = Callable[..., UavState]
RING_ORDER = ["uav-1", "uav-3", "uav-2", "uav-4"]
SPEC = load_preset("paper-4uav-ring")


def run(coro: Coroutine[Any, Any, T]) -> T:
    return asyncio.run(coro)


def _no_sleep(_s: float) -> None:
    """Retries follow at once."""


@dataclass
class World:
    services: Services
    manager: FormationManager
    registry: FleetRegistry
    bus: InMemoryBus
    engine: Engine
    worker: ManagerWorker
    published: list[tuple[str, list[dict[str, Any]]]] = field(default_factory=list)


class Revoker:
    """Revokes in the store (the Authenticator's job, without its cache)."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def revoke(self, token_id: str) -> bool:
        with writes(self.engine).begin() as conn:
            return repo.revoke_token(conn, token_id, keep_last_admin=True)


def _engine(path: Path) -> Engine:
    url = f"sqlite:///{path}"
    upgrade(url)
    return make_engine(url)


@pytest.fixture
def world(tmp_path: Path, bus: InMemoryBus, clock: ManualClock) -> Iterator[World]:
    engine = _engine(tmp_path / "services.db")
    registry = FleetRegistry(clock=clock)
    published: list[tuple[str, list[dict[str, Any]]]] = []
    events = EventLog(engine, publish=lambda mission_id, items: published.append((mission_id, items)))
    manager = FormationManager(
        bus, registry, clock=clock, policy=CommandPolicy(timeout_s=0.01, attempts=2), sleep=_no_sleep,
        on_event=events.queue,
    )  # fmt: skip
    worker = ManagerWorker(lambda: None, period_s=10.0)
    services = build_services(
        engine=engine, manager=manager, registry=registry, persister=MissionPersister(engine), events=events,
        submit=worker.submit, revoker=Revoker(engine), separation_horizontal_m=30.0, separation_vertical_m=10.0,
    )  # fmt: skip
    worker.start()
    try:
        yield World(services, manager, registry, bus, engine, worker, published)
    finally:
        worker.stop()
        engine.dispose()


def _pos(bearing_deg: float, radius_m: float = 300.0) -> tuple[float, float]:
    b = math.radians(bearing_deg)
    return radius_m * math.cos(b), radius_m * math.sin(b)


def _hear(w: World, make_state: StateFactory, m: Mission | None, bearings_deg: dict[str, float]) -> None:
    """The registry hears these UAVs (tracking ``m`` when given) and the fleet snapshot is refreshed."""
    for u, b in bearings_deg.items():
        plan = m.plan_of(u) if m is not None else None
        extra: dict[str, Any] = {}
        if m is not None:
            extra = {"mode": "tracking", "mission_id": m.id, "slot": plan.slot if plan else None,
                     "bearing_rad": math.radians(b)}  # fmt: skip
        w.registry.observe_state(make_state(u, *_pos(b), **extra))
    w.registry.update()
    w.worker.submit(w.services.fleet.refresh).result(5)


def _stored_types(w: World, mission_id: str) -> list[str]:
    return [e.type for e in w.services.events.of_mission(mission_id, limit=100, offset=0)]


# -- missions: create / read ----------------------------------------------------------------
def test_create_stores_a_draft_that_reads_back(world: World) -> None:
    missions = world.services.missions
    view = run(missions.create(SPEC, target_id="target-7"))
    rec = view.record
    assert (rec.state, rec.version, rec.target_id, rec.name, view.uavs) == ("draft", 1, "target-7", SPEC.name, [])
    assert missions.get(rec.id) == view and missions.exists(rec.id)
    assert [v.record.id for v in missions.page(state="draft")] == [rec.id]
    assert missions.page(state="running") == []
    assert world.manager.get(rec.id).state == "draft"


def test_a_create_the_store_refuses_leaves_no_managed_mission(world: World) -> None:
    class Refusing(MissionPersister):
        def create_snapshot(self, snap: MissionSnapshot) -> Any:  # on the store writer's thread
            raise RuntimeError("disk full")

    world.services.jobs.persister = Refusing(world.engine)
    with pytest.raises(RuntimeError, match="disk full"):
        run(world.services.missions.create(SPEC))
    assert world.manager.missions() == [] and world.services.missions.page() == []
    # and no later settle writes it (it was taken as written while being created, then forgotten)
    world.worker.submit(world.services.jobs.settle).result(5)
    run(world.services.jobs.written())
    assert world.services.missions.page() == []


def test_a_bad_target_id_is_an_invalid_value(world: World) -> None:
    with pytest.raises(se.InvalidValue) as err:
        run(world.services.missions.create(SPEC, target_id="Bad Target"))
    assert isinstance(err.value, ValueError) and "target id" in str(err.value)
    assert world.manager.missions() == []


def test_unknown_and_malformed_missions_are_not_found(world: World) -> None:
    missions = world.services.missions
    with pytest.raises(se.MissionNotFound, match=r"^no mission 'm-nope'$"):
        missions.get("m-nope")
    with pytest.raises(LookupError, match=r"^no mission 'Bad Id!': mission id "):
        missions.get("Bad Id!")
    for op in (missions.start("m-nope"), missions.abort("m-nope", reason="x"), missions.delete("m-nope")):
        with pytest.raises(se.MissionNotFound):
            run(op)
    assert not missions.exists("m-nope")


# -- missions: operations -------------------------------------------------------------------
def test_a_start_no_uav_took_is_start_failed_with_every_result(world: World) -> None:
    for u in RING_ORDER:
        world.bus.behave(u, Silent())
    mission_id = run(world.services.missions.create(SPEC)).record.id
    with pytest.raises(se.StartFailed) as err:
        run(world.services.missions.start(mission_id, time_scale=10.0))
    assert isinstance(err.value, ValueError)
    assert str(err.value) == f"mission {mission_id!r} did not start: no UAV acked its assignment"
    assert {u: (r.op, r.outcome) for u, r in err.value.results.items()} == dict.fromkeys(
        RING_ORDER, ("assign", "no_reply")
    )
    assert world.services.missions.get(mission_id).record.state == "draft"
    assert _stored_types(world, mission_id) == ["mission.start_failed"]  # stored before the answer


def test_a_start_answers_the_running_mission_results_and_events(world: World) -> None:
    missions = world.services.missions
    mission_id = run(missions.create(SPEC)).record.id
    op = run(missions.start(mission_id, time_scale=10.0, lead_s=0.5))
    assert op.mission.record.state == "running" and op.mission.record.time_scale == 10.0
    assert [u.uav_id for u in sorted(op.mission.uavs, key=lambda u: u.slot)] == RING_ORDER
    assert {u: (r.op, r.outcome) for u, r in op.results.items()} == dict.fromkeys(RING_ORDER, ("start", "ok"))
    assert [e.type for e in op.events] == ["mission.started"]
    stored = world.services.events.of_mission(mission_id, limit=10, offset=0)
    assert [(e.type, e.actor) for e in stored] == [("mission.started", "ground-station")]
    assert world.published == [(mission_id, [stored[0].model_dump()])]  # fanned out as stored
    with pytest.raises(se.InvalidState, match="it is running"):
        run(missions.start(mission_id))
    with pytest.raises(se.InvalidState, match="cannot delete"):
        run(missions.delete(mission_id))


def test_abort_complete_and_delete(world: World) -> None:
    missions = world.services.missions
    a = run(missions.create(SPEC)).record.id
    b = run(missions.create(SPEC)).record.id
    run(missions.start(b))
    done = run(missions.complete(b))
    assert done.mission.record.state == "completed" and {r.op for r in done.results.values()} == {"release"}
    aborted = run(missions.abort(a, reason="ops"))
    assert aborted.mission.record.state == "aborted" and aborted.results == {}
    assert aborted.events[0].detail["reason"] == "ops"
    with pytest.raises(se.InvalidState):
        run(missions.complete(a))
    run(missions.delete(a))
    with pytest.raises(se.MissionNotFound):
        missions.get(a)
    assert [m.id for m in world.manager.missions()] == [b]
    assert _stored_types(world, a) == ["mission.aborted"]  # the events stay


def test_join_refused_failed_and_done(world: World, make_state: StateFactory) -> None:
    missions = world.services.missions
    mission_id = run(missions.create(SPEC)).record.id
    run(missions.start(mission_id))
    m = world.manager.get(mission_id)
    with pytest.raises(se.JoinRefused, match="has not reported a state"):
        run(missions.join(mission_id, "uav-5"))
    _hear(world, make_state, m, {"uav-1": 10.0, "uav-3": 100.0, "uav-2": 190.0, "uav-4": 280.0})
    _hear(world, make_state, None, {"uav-5": 150.0, "uav-6": 60.0})
    world.bus.behave("uav-5", Refuse("not mine"))
    with pytest.raises(se.JoinFailed) as err:
        run(missions.join(mission_id, "uav-5"))
    assert str(err.value) == f"uav-5 did not join mission {mission_id!r}: assign refused: not mine"
    assert list(err.value.results) == ["uav-5"]
    op = run(missions.join(mission_id, "uav-6"))
    assert [u.uav_id for u in sorted(op.mission.uavs, key=lambda u: u.slot)] == [
        "uav-1", "uav-6", "uav-3", "uav-2", "uav-4"
    ]  # fmt: skip
    assert op.mission.links["uav-6"] == "active"
    assert [e.type for e in op.events] == ["mission.replanned", "uav.joined"]


# -- fleet ----------------------------------------------------------------------------------
def test_the_fleet_merges_the_snapshot_and_the_store(world: World, make_state: StateFactory) -> None:
    fleet = world.services.fleet
    with writes(world.engine).begin() as conn:
        repo.upsert_uavs(conn, [UavSeen("uav-old", 1_000, "idle")])
    _hear(world, make_state, None, {"uav-1": 0.0})
    listed = fleet.all()
    assert [u["uav_id"] for u in listed] == ["uav-1", "uav-old"]
    assert listed[0]["link"] == "active" and listed[0]["last_state"]["x_m"] == pytest.approx(300.0)
    assert listed[1]["link"] is None and listed[1]["reason"] == "not heard since the ground station started"
    assert fleet.get("uav-old")["mode"] == "idle" and fleet.links() == {"uav-1": "active"}
    with pytest.raises(se.UavNotFound, match=r"^no uav 'uav-x': never heard$"):
        fleet.get("uav-x")
    with pytest.raises(se.UavNotFound, match=r"^no uav 'Bad!': uav id "):
        fleet.get("Bad!")


def test_commands_answer_a_result_per_uav(world: World, make_state: StateFactory) -> None:
    fleet = world.services.fleet
    _hear(world, make_state, None, {"uav-1": 0.0, "uav-2": 90.0, "uav-3": 180.0})
    world.bus.behave("uav-2", Silent())
    world.bus.behave("uav-3", Refuse("not holding"))
    results = run(fleet.command("resume", ["uav-1", "uav-2", "uav-3"], actor="ops"))
    assert {u: (r.outcome, r.attempts) for u, r in results.items()} == {
        "uav-1": ("ok", 1), "uav-2": ("no_reply", 2), "uav-3": ("refused", 1)
    }  # fmt: skip
    assert all(r.command_id.startswith("api.resume.") for r in results.values())
    with pytest.raises(se.CommandRefused, match=r"^uav-3 refused hold: not holding$"):
        run(fleet.command_one("uav-3", "hold", actor="ops"))
    with pytest.raises(se.CommandNoReply) as err:
        run(fleet.command_one("uav-2", "hold", actor="ops"))
    assert isinstance(err.value, TimeoutError) and err.value.result.attempts == 2
    assert run(fleet.command_one("uav-1", "hold", actor="ops")).ok
    with pytest.raises(se.UavNotFound, match="not heard since the ground station started"):
        run(fleet.command("hold", ["uav-1", "uav-9"], actor="ops"))
    assert world.bus.sent_to("uav-9") == [] and len(world.bus.sent_to("uav-1")) == 2  # nothing sent to anyone


def test_a_released_uav_leaves_its_formation(world: World, make_state: StateFactory) -> None:
    mission_id = run(world.services.missions.create(SPEC)).record.id
    run(world.services.missions.start(mission_id))
    m = world.manager.get(mission_id)
    _hear(world, make_state, m, {"uav-1": 10.0, "uav-3": 100.0, "uav-2": 190.0, "uav-4": 280.0})
    result = run(world.services.fleet.command_one("uav-3", "release", actor="ops"))
    assert result.ok and result.command_id.startswith("api.release.")
    assert world.bus.sent_to("uav-3", "release")[0].mission_id == mission_id
    view = world.services.missions.get(mission_id)
    assert sorted(u.uav_id for u in view.uavs) == ["uav-1", "uav-2", "uav-4"]  # persisted before the answer
    removed = world.services.events.of_mission(mission_id, limit=10, offset=0, type_prefix="uav.removed")
    assert removed[0].detail["reason"] == "release commanded by ops"


# -- mission data ---------------------------------------------------------------------------
def test_mission_data_graph_telemetry_metrics(world: World) -> None:
    data = world.services.data
    mission_id = run(world.services.missions.create(SPEC)).record.id
    g = data.graph(mission_id)
    assert g.slot_ids == RING_ORDER and g.graph["kind"] == "ring" and g.mission.record.id == mission_id
    assert g.graph["in_degree"] == [2, 2, 2, 2] and g.graph["has_spanning_tree"] is True
    with pytest.raises(se.InvalidParameter, match=r"^since_s \(5.0\) is after until_s \(1.0\)$"):
        data.telemetry(mission_id, None, 5.0, 1.0, 100)
    with pytest.raises(se.MissionNotFound):
        data.telemetry("m-nope", None, 5.0, 1.0, 100)  # the mission is checked first
    assert data.telemetry(mission_id, None, None, None, 100) == []
    assert "".join(data.telemetry_csv(mission_id, None, None, None)) == ",".join(repo.TELEMETRY_COLUMNS) + "\n"
    metrics = data.metrics(mission_id)
    assert (metrics["live"], metrics["stored_samples_total"], metrics["n_uavs"], metrics["spacing_deg"]) == (
        False, 0, 0, None
    )  # fmt: skip


# -- events ---------------------------------------------------------------------------------
def _wire_shape(rec: EventRecord) -> dict[str, Any]:
    """The event JSON the API and the WebSocket have always sent (the contract, spelled out)."""
    return {
        "id": rec.id, "mission_id": rec.mission_id, "type": rec.type, "detail": rec.detail, "actor": rec.actor,
        "result": rec.result, "t_s": rec.t_s, "stamp_ns": rec.stamp_ns, "created_at": rec.created_at.isoformat(),
    }  # fmt: skip


def test_event_out_is_the_record_as_json_byte_for_byte(world: World) -> None:
    assert list(EventOut.model_fields) == [f.name for f in dataclasses.fields(EventRecord)]
    with writes(world.engine).begin() as conn:
        rec = repo.append_event(conn, "audit.post", detail={"n": 1.5, "path": "/x"}, actor="ops", result="ok",
                                t_s=2.25, stamp_ns=1_765_700_000_000_000_001)  # fmt: skip
    out = EventOut.of(rec).model_dump()
    assert wm.encode(wm.event_frame("m-1", out)) == wm.encode(wm.event_frame("m-1", _wire_shape(rec)))
    assert list(out) == list(_wire_shape(rec))


def test_the_log_stores_queued_events_in_one_flush_and_keeps_them_if_refused(
    world: World, tmp_path: Path, clock: ManualClock
) -> None:
    m = world.manager.create(SPEC, "m-q")
    broken = make_engine(f"sqlite:///{tmp_path / 'empty.db'}")  # no tables: every write fails
    published: list[str] = []
    log = EventLog(broken, publish=lambda mission_id, items: published.extend(e["type"] for e in items), max_pending=2)
    for t in ("a.one", "a.two", "a.three"):
        log.queue(world.manager.emit(t, m, {}))
    assert (log.pending, log.dropped) == (2, 1)  # bounded: the oldest went
    assert log.flush() == [] and log.pending == 2 and published == []
    log.engine = world.engine
    stored = log.flush()
    assert [e.type for e in stored] == published == ["a.two", "a.three"] and log.pending == 0
    recorded = log.record("audit.delete", mission_id="m-q", detail={"status": 204}, actor="ops", result="ok")
    assert recorded is not None and recorded.actor == "ops" and published[-1] == "audit.delete"
    assert log.record("Bad Type", mission_id=None, detail={}) is None  # refused by the store: logged, not raised
    broken.dispose()


# -- jobs, tokens, the error table ----------------------------------------------------------
def test_a_stopped_manager_thread_is_unavailable(world: World) -> None:
    world.worker.stop()
    with pytest.raises(se.Unavailable, match="shutting down"):
        run(world.services.missions.create(SPEC))


def test_tokens_create_revoke_and_refuse(world: World) -> None:
    tokens = world.services.tokens
    admin = tokens.create("admin", "admin")
    viewer = tokens.create(" wall ", "viewer")
    assert [t.name for t in tokens.all()] == ["admin", "wall"]
    tokens.revoke(viewer.record.id)
    with pytest.raises(se.TokenNotFound, match=r"is already revoked$"):
        tokens.revoke(viewer.record.id)
    with pytest.raises(se.TokenNotFound, match=r"^no token 'nope'$"):
        tokens.revoke("nope")
    with pytest.raises(se.LastAdminToken):
        tokens.revoke(admin.record.id)


# -- the store writer: the manager thread never waits for the store (issue 16 target 2) -----


class _BlockingLog(EventLog):
    """Stores as EventLog does, once ``release`` is set (a store held by another writer)."""

    def __init__(self, engine: Engine) -> None:
        super().__init__(engine)
        self.entered = threading.Event()
        self.release = threading.Event()

    def _store(self, events: Any) -> Any:
        self.entered.set()
        assert self.release.wait(30)
        return super()._store(events)


def test_a_settle_hands_the_write_over_and_the_manager_thread_goes_on(world: World) -> None:
    blocking = _BlockingLog(world.engine)
    jobs = world.services.jobs
    jobs.events = blocking
    m = world.manager.create(SPEC, "m-w")
    world.manager.on_event = blocking.queue
    world.worker.submit(lambda: world.manager.emit("mission.note", m, {"n": 1})).result(5)
    write = world.worker.submit(jobs.settle).result(5)  # the tick's settle: returns with the write pending
    assert write is not None and blocking.entered.wait(10) and not write.done()
    assert world.worker.submit(lambda: "free").result(10) == "free"  # the manager thread is not held
    answered = threading.Event()

    def api_call() -> None:  # a job that changed something answers once its writes are in the store
        run(jobs.run(lambda: world.manager.emit("mission.note", m, {"n": 2})))
        answered.set()

    caller = threading.Thread(target=api_call)
    caller.start()
    assert not answered.wait(0.5)  # its write is queued behind the held one
    blocking.release.set()
    caller.join(10)
    assert answered.is_set() and write.done()
    notes = [e.detail for e in world.services.events.of_mission("m-w", limit=10, offset=0)]
    assert notes == [{"n": 1}, {"n": 2}]


def test_a_store_locked_by_another_writer_holds_the_write_not_the_manager_thread(world: World, tmp_path: Path) -> None:
    """A real SQLite file whose write lock another connection holds (as the storage worker's telemetry
    commit does): the tick's settle returns, the manager thread answers another job, and the mission and
    its events land once the lock is released."""
    url = f"sqlite:///{tmp_path / 'services.db'}"
    patient = make_engine(url, lock_timeout_s=60.0)
    jobs = world.services.jobs
    jobs.persister = MissionPersister(patient)
    jobs.events.engine = patient
    m = world.manager.create(SPEC, "m-locked")
    world.worker.submit(lambda: world.manager.emit("mission.note", m, {})).result(5)
    holder = sqlite3.connect(tmp_path / "services.db", timeout=1.0, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")  # the write lock
    try:
        write = world.worker.submit(jobs.settle).result(10)
        assert write is not None
        assert world.worker.submit(lambda: "free").result(10) == "free"
        assert not write.done() and world.services.missions.page() == []
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    write.result(30)
    assert [v.record.id for v in world.services.missions.page()] == ["m-locked"]
    assert _stored_types(world, "m-locked") == ["mission.note"]
    patient.dispose()


def test_settles_while_the_store_is_held_are_written_together_in_order(world: World) -> None:
    """However many ticks settle while a write waits for the store, the writer's queue holds one more
    write, not one per tick (a slow store cannot grow a backlog), and every event lands in order."""
    blocking = _BlockingLog(world.engine)
    jobs = world.services.jobs
    jobs.events = blocking
    m = world.manager.create(SPEC, "m-c")
    world.manager.on_event = blocking.queue

    def tick(n: int) -> Any:
        world.manager.emit("mission.note", m, {"n": n})
        return jobs.settle()

    first = world.worker.submit(lambda: tick(0)).result(5)
    assert blocking.entered.wait(10)
    writes_before = jobs.writer.writes
    later = [world.worker.submit(lambda n=n: tick(n)).result(5) for n in range(1, 6)]
    assert len({id(f) for f in later}) == 1 and later[0] is not first and jobs.writer.pending == 2
    blocking.release.set()
    later[0].result(10)
    assert jobs.writer.writes - writes_before == 2  # the held write and ONE write of the five settles
    notes = [e.detail["n"] for e in world.services.events.of_mission("m-c", limit=10, offset=0)]
    assert notes == [0, 1, 2, 3, 4, 5]


def test_after_the_writer_closed_a_settle_writes_at_once(world: World) -> None:
    """A stopping station's last settles: the writer is closed, so each write runs on the manager
    thread there and then (no deadlock on the settle's own lock), and none is lost."""
    jobs = world.services.jobs
    m = world.manager.create(SPEC, "m-late")
    assert jobs.close()
    for n in range(3):
        world.worker.submit(lambda n=n: world.manager.emit("mission.note", m, {"n": n})).result(5)
        write = world.worker.submit(jobs.settle).result(10)
        assert write is not None and write.done()
    assert [e.detail["n"] for e in world.services.events.of_mission("m-late", limit=10, offset=0)] == [0, 1, 2]
    assert [v.record.id for v in world.services.missions.page()] == ["m-late"]
