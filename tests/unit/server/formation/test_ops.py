"""Operations that never hold up the manager's loop (server/formation/ops.py; issue 16 target 2).

A real :class:`ManagerWorker` thread ticks while the operations' command batches wait on a host
held by the test (:class:`HeldBus`: an in-memory bus whose chosen commands block until released);
the operations run through an :class:`OpRunner` as the station runs them.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future
from typing import Any

import pytest

from protocol import Command, CommandReply
from protocol.mission import MissionSpec
from protocol.presets import load_preset
from server.bus.base import BusError
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.commands import UavResult
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager, OperationResult
from server.formation.mission import Mission, MissionNotFound
from server.formation.ops import Batch, Op, OpRunner, no_commands, run_inline
from server.formation.supervisor import FleetSupervisor
from server.formation.worker import ManagerWorker, WorkerStopped
from server.services.jobs import ManagerJobs
from tests.waiting import wait_until

RING = ["uav-1", "uav-2", "uav-3", "uav-4"]


class HeldBus(InMemoryBus):
    """Commands ``(uav_id, op)`` in :meth:`hold` block (the host sits on them) until :meth:`release`."""

    def __init__(self) -> None:
        super().__init__()
        self._held: set[tuple[str, str]] = set()
        self.waiting = threading.Semaphore(0)
        """Released once per held command that arrived."""
        self._gate = threading.Event()

    def hold(self, uav_id: str, op: str) -> None:
        self._held.add((uav_id, op))
        self._gate.clear()

    def release(self) -> None:
        self._held.clear()
        self._gate.set()

    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        if (uav_id, command.op) in self._held:
            self.waiting.release()
            assert self._gate.wait(30.0), "the test never released the host"
        return super().send_command(uav_id, command, timeout_s)


class Station:
    """A manager on its worker thread with an OpRunner, as server/station.py wires them."""

    def __init__(self, bus: HeldBus, registry: FleetRegistry, clock: ManualClock) -> None:
        self.bus, self.registry, self.clock = bus, registry, clock
        self.manager = FormationManager(bus, registry, clock=clock, sleep=lambda _: None, gap_refresh_timeout_s=None)
        self.settled = 0
        self.ticks = 0
        self.worker = ManagerWorker(self._tick, period_s=0.01)
        self.ops = OpRunner(self.manager.sender, self.worker.submit, after_step=self._settle)
        self.supervisor = FleetSupervisor(self.manager, BusInbox(bus, clock=clock), run_op=self.ops.run)
        self.worker.start()

    def _tick(self) -> None:
        self.ticks += 1

    def _settle(self) -> None:
        self.settled += 1

    def on_thread(self, fn: Callable[[], Any]) -> Any:
        return self.worker.submit(fn).result(timeout=10)

    def run(self, key: str | None, make: Callable[[], Op[Any]]) -> Future[Any]:
        handed: Future[Any] = self.on_thread(lambda: self.ops.run(key, make()))
        return handed

    def events(self) -> list[str]:
        return self.on_thread(lambda: [e.type for e in self.manager.events])  # type: ignore[no-any-return]

    def stop(self) -> None:
        self.bus.release()
        self.worker.stop()
        self.ops.close()


@pytest.fixture
def station(registry: FleetRegistry, clock: ManualClock) -> Iterator[Station]:
    s = Station(HeldBus(), registry, clock)
    yield s
    s.stop()


def _create(s: Station, mission_id: str = "m1") -> None:
    s.on_thread(lambda: s.manager.create(load_preset("paper-4uav-ring"), mission_id))


def _start(s: Station, mission_id: str = "m1") -> Future[OperationResult]:
    return s.run(mission_id, lambda: s.manager.start_op(mission_id, s.clock.wall_ns(), time_scale=20.0))


def _ticks_go_on(s: Station, n: int = 5) -> bool:
    before = s.ticks
    return wait_until(lambda: s.ticks >= before + n, 10.0, 0.005)


# -- the drivers ----------------------------------------------------------------------------
def _two_batches(log: list[str]) -> Op[list[str]]:
    first = yield Batch({})
    log.append(f"first {sorted(first)}")
    second = yield Batch({"uav-1": _cmd("hold")})
    log.append(f"second {second['uav-1'].outcome}")
    return log


def _cmd(op: str) -> Command:
    return Command(op=op, command_id=f"t.{op}", stamp_ns=1, t_s=0.0)  # type: ignore[arg-type]


def test_run_inline_sends_each_batch_and_returns_the_result(bus: InMemoryBus, clock: ManualClock) -> None:
    manager = FormationManager(bus, FleetRegistry(clock=clock), clock=clock)
    assert run_inline(_two_batches([]), manager.sender) == ["first []", "second ok"]
    assert [s.command.op for s in bus.sent] == ["hold"]
    assert manager.inline(no_commands(lambda: 7)) == 7


def test_a_start_waits_for_its_answers_while_the_manager_ticks(station: Station) -> None:
    s = station
    _create(s)
    s.bus.hold("uav-3", "start")
    started = _start(s)
    assert s.bus.waiting.acquire(timeout=10)
    assert _ticks_go_on(s)  # the manager's loop is not waiting on uav-3's host
    assert not started.done() and s.events() == []  # the start has no result, no event yet
    assert s.on_thread(lambda: s.manager.get("m1").state) == "assigned"
    s.bus.release()
    r = started.result(timeout=10)
    assert r.refusal is None and r.mission is not None and r.mission.active == set(RING)
    assert s.events() == ["mission.started"] and s.ops.busy() == 0
    assert s.settled >= 3  # after the assign step, the start step and the end


def test_start_then_abort_at_once_runs_one_after_the_other(station: Station) -> None:
    s = station
    _create(s)
    s.bus.hold("uav-2", "assign")
    started = _start(s)
    aborted = s.run("m1", lambda: s.manager.abort_op("m1", reason="operator"))
    assert s.bus.waiting.acquire(timeout=10) and _ticks_go_on(s)
    assert not started.done() and not aborted.done() and s.ops.busy() == 2
    s.bus.release()
    assert started.result(timeout=10).refusal is None
    a = aborted.result(timeout=10)
    assert a.mission is not None and a.mission.state == "aborted" and set(a.results) == set(RING)
    assert s.events() == ["mission.started", "mission.aborted"]
    for u in RING:  # per UAV: assign, start, then abort, never overtaken
        assert [c.op for c in s.bus.sent_to(u)] == ["assign", "start", "abort"]


def test_a_uav_lost_during_a_start_is_replanned_away_once_the_start_is_done(station: Station) -> None:
    s = station
    _create(s)
    for u in RING:
        s.bus.inject_liveliness(u, True)
    s.on_thread(s.supervisor.step)
    s.bus.hold("uav-1", "start")
    started = _start(s)
    assert s.bus.waiting.acquire(timeout=10)
    s.bus.inject_liveliness("uav-4", False)  # its host dies while uav-1 sits on its start
    report = s.on_thread(s.supervisor.step)
    assert report.losses == [] and s.ops.busy() == 2  # the loss waits for the start, the tick does not
    assert _ticks_go_on(s)
    s.bus.release()
    assert started.result(timeout=10).refusal is None
    assert wait_until(lambda: s.ops.busy() == 0, 10.0, 0.01)
    m = s.on_thread(lambda: s.manager.get("m1"))
    assert m.slot_ids == ["uav-1", "uav-3", "uav-2"] and m.removed == {"uav-4": "liveliness token deleted"}
    assert s.events() == ["uav.discovered"] * 4 + ["mission.started", "uav.lost", "mission.replanned"]


def test_a_loss_in_another_mission_is_replanned_while_a_start_waits(station: Station) -> None:
    s = station
    for u in RING:
        s.bus.inject_liveliness(u, True)
    s.on_thread(s.supervisor.step)
    _create(s, "m1")
    assert _start(s, "m1").result(timeout=10).refusal is None
    chain = load_preset("paper-4uav-chain").model_dump()
    for u in chain["uavs"]:
        u["id"] = f"b-{u['id']}"
    s.on_thread(lambda: s.manager.create(MissionSpec.model_validate(chain), "m2"))
    s.bus.hold("b-uav-1", "assign")
    second = _start(s, "m2")
    assert s.bus.waiting.acquire(timeout=10)
    s.bus.inject_liveliness("uav-3", False)
    s.on_thread(s.supervisor.step)
    assert wait_until(lambda: "mission.replanned" in s.events(), 10.0, 0.01)  # m1 goes on beside m2's start
    assert "uav-3" not in s.on_thread(lambda: s.manager.get("m1")).slot_ids and not second.done()
    s.bus.release()
    assert second.result(timeout=10).refusal is None


def test_stopping_with_operations_in_flight_fails_them_at_once(station: Station) -> None:
    s = station
    _create(s)
    s.bus.hold("uav-2", "assign")
    started = _start(s)
    queued = s.run("m1", lambda: s.manager.abort_op("m1"))
    assert s.bus.waiting.acquire(timeout=10)
    assert s.worker.stop()
    s.ops.close()
    for f in (started, queued):
        with pytest.raises(WorkerStopped):
            f.result(timeout=5)
    assert s.ops.busy() == 0
    with pytest.raises(WorkerStopped):
        s.ops.run("m1", no_commands(lambda: None)).result(timeout=5)


def test_an_operation_that_fails_reports_through_its_future_and_its_key_goes_on(station: Station) -> None:
    s = station
    failed = s.run("nope", lambda: s.manager.start_op("nope", 0))
    after = s.run("nope", lambda: no_commands(lambda: "next"))
    with pytest.raises(MissionNotFound):
        failed.result(timeout=10)
    assert after.result(timeout=10) == "next"


def test_a_failing_batch_is_thrown_into_its_operation(station: Station) -> None:
    s = station

    def broken(*_: Any, **__: Any) -> dict[str, UavResult]:
        raise RuntimeError("the bus broke")

    s.ops.sender.send_all = broken  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="the bus broke"):
        s.run(None, lambda: _two_batches([])).result(timeout=10)
    assert s.ops.busy() == 0


def test_max_batches_must_be_positive(station: Station) -> None:
    with pytest.raises(ValueError, match="max_batches"):
        OpRunner(station.manager.sender, station.worker.submit, max_batches=0)


class _Persister:
    """Records the missions each settle handed over (the logic under test is which ones)."""

    def __init__(self) -> None:
        self.synced: list[list[str]] = []

    def changed(self, missions: Iterable[Mission]) -> list[object]:
        self.synced.append([m.id for m in missions])
        return []  # nothing for the store writer


class _Events:
    def take(self) -> list[object]:
        return []


def test_a_mission_between_two_steps_is_persisted_once_its_operation_ended(station: Station) -> None:
    s = station
    persister = _Persister()
    jobs = ManagerJobs(s.worker.submit, manager=s.manager, persister=persister, events=_Events())  # type: ignore[arg-type]
    _create(s)
    _create(s, "m2")
    s.bus.hold("uav-4", "start")
    started: Future[OperationResult] = s.on_thread(
        lambda: jobs.ops.run("m1", s.manager.start_op("m1", s.clock.wall_ns()))
    )
    assert s.bus.waiting.acquire(timeout=10)
    assert jobs.ops.midway() == {"m1"}
    s.on_thread(jobs.settle)  # the tick's settle, mid-start
    assert persister.synced and all(ids == ["m2"] for ids in persister.synced)  # m1 held, m2 not
    s.bus.release()
    assert started.result(timeout=10).refusal is None
    assert jobs.ops.midway() == set() and "m1" in persister.synced[-1]  # handed over before the answer
    jobs.ops.close()
    jobs.close()
