"""The bus seam and the command sender: scripted agents, retries with the same command_id, one result per UAV."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest

from protocol import Command, CommandReply, UavState
from server.bus.base import BusError, CallbackList
from server.bus.memory_bus import Ack, InMemoryBus, LostReply, Refuse, Silent
from server.fleet.commands import CommandPolicy, CommandSender

StateFactory = Callable[..., UavState]
"""The ``make_state`` fixture (conftest)."""


def _cmd(op: str = "hold", command_id: str = "c-1") -> Command:
    return Command(op=op, command_id=command_id, stamp_ns=1, t_s=0.0, mission_id="m1")  # type: ignore[arg-type]


def test_memory_bus_default_ack_reports_mode_machine_mode(bus: InMemoryBus) -> None:
    reply = bus.send_command("uav-1", _cmd("start"), 2.0)
    assert isinstance(reply, CommandReply)
    assert (reply.ok, reply.reason, reply.mode, reply.command_id, reply.uav_id) == (
        True,
        "",
        "tracking",
        "c-1",
        "uav-1",
    )


def test_memory_bus_refuse_and_silent(bus: InMemoryBus) -> None:
    bus.behave("uav-1", Refuse("hold needs mode 'tracking', not 'idle'"))
    bus.behave("uav-2", Silent())
    refused = bus.send_command("uav-1", _cmd(), 2.0)
    assert isinstance(refused, CommandReply) and not refused.ok
    assert refused.reason == "hold needs mode 'tracking', not 'idle'"
    silent = bus.send_command("uav-2", _cmd(), 1.5)
    assert silent == BusError("no reply within 1.5 s")


def test_memory_bus_per_op_behaviour_and_queue_order(bus: InMemoryBus) -> None:
    bus.behave("uav-1", Refuse("no"), op="start")
    bus.queue("uav-1", Silent(), Ack(mode="hold"))
    assert isinstance(bus.send_command("uav-1", _cmd("hold", "a"), 1.0), BusError)
    second = bus.send_command("uav-1", _cmd("hold", "b"), 1.0)
    assert isinstance(second, CommandReply) and second.mode == "hold"
    third = bus.send_command("uav-1", _cmd("start", "c"), 1.0)
    assert isinstance(third, CommandReply) and not third.ok
    fourth = bus.send_command("uav-1", _cmd("hold", "d"), 1.0)
    assert isinstance(fourth, CommandReply) and fourth.ok


def test_sender_retries_with_the_same_command_id_then_reports_no_reply(bus: InMemoryBus) -> None:
    bus.behave("uav-1", Silent())
    sleeps: list[float] = []
    sender = CommandSender(bus, CommandPolicy(timeout_s=0.5, attempts=3, retry_delay_s=0.25), sleep=sleeps.append)
    result = sender.send("uav-1", _cmd("hold", "same-id"))
    assert (result.outcome, result.attempts, result.reason) == ("no_reply", 3, "no reply within 0.5 s")
    sent = bus.sent_to("uav-1")
    assert [c.command_id for c in sent] == ["same-id"] * 3
    assert all(s.timeout_s == 0.5 for s in bus.sent)
    assert sleeps == [0.25, 0.25]  # between attempts, not after the last


def test_sender_retry_after_lost_reply_gets_the_first_reply_without_acting_twice(bus: InMemoryBus) -> None:
    bus.queue("uav-1", LostReply(mode="hold"), Refuse("would be a second action"))
    result = CommandSender(bus, sleep=lambda _: None).send("uav-1", _cmd("hold", "x-1"))
    assert (result.outcome, result.attempts, result.mode) == ("ok", 2, "hold")
    assert [c.command_id for c in bus.sent_to("uav-1")] == ["x-1", "x-1"]


def test_sender_refusal_is_final(bus: InMemoryBus) -> None:
    bus.behave("uav-1", Refuse("no mission to abort"))
    result = CommandSender(bus, sleep=lambda _: None).send("uav-1", _cmd("abort"))
    assert (result.outcome, result.reason, result.attempts) == ("refused", "no mission to abort", 1)
    assert len(bus.sent) == 1


class _ErrorBus(InMemoryBus):
    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        super().send_command(uav_id, command, timeout_s)
        return BusError("error reply: malformed command: ...", retry=False)


def test_sender_does_not_retry_an_error_reply() -> None:
    bus = _ErrorBus()
    result = CommandSender(bus, sleep=lambda _: None).send("uav-1", _cmd())
    assert (result.outcome, result.attempts) == ("refused", 1)
    assert result.reason.startswith("error reply")


def test_send_all_one_silent_uav_does_not_fail_the_others(bus: InMemoryBus) -> None:
    bus.behave("uav-2", Silent())
    bus.behave("uav-3", Refuse("busy: tracking mission 'other'; release it first"))
    sender = CommandSender(bus, sleep=lambda _: None)
    results = sender.send_all({u: _cmd("hold", f"id-{u}") for u in ("uav-1", "uav-2", "uav-3", "uav-4")})
    assert list(results) == ["uav-1", "uav-2", "uav-3", "uav-4"]
    assert {u: r.outcome for u, r in results.items()} == {
        "uav-1": "ok",
        "uav-2": "no_reply",
        "uav-3": "refused",
        "uav-4": "ok",
    }
    assert results["uav-3"].reason == "busy: tracking mission 'other'; release it first"
    assert results["uav-2"].attempts == 3 and results["uav-1"].attempts == 1
    assert {c.command_id for c in bus.sent_to("uav-2")} == {"id-uav-2"}


def test_policy_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="attempts"):
        CommandPolicy(attempts=0)
    with pytest.raises(ValueError, match="timeout_s"):
        CommandPolicy(timeout_s=float("nan"))
    with pytest.raises(ValueError, match="retry_delay_s"):
        CommandPolicy(retry_delay_s=-1.0)


def test_registrations_cancel_and_a_failing_callback_does_not_stop_others(
    bus: InMemoryBus, make_state: StateFactory
) -> None:
    got: list[str] = []

    def broken(_: UavState) -> None:
        raise RuntimeError("consumer bug")

    bad = bus.on_state(broken)
    good = bus.on_state(lambda s: got.append(s.uav_id))
    bus.inject_state(make_state("uav-1"))
    assert got == ["uav-1"]
    good.cancel()
    good.cancel()  # idempotent
    bad.cancel()
    bus.inject_state(make_state("uav-2"))
    assert got == ["uav-1"] and not good.active


def test_liveliness_registration_replays_the_uavs_alive_now(bus: InMemoryBus) -> None:
    bus.inject_liveliness("uav-1", True)
    bus.inject_liveliness("uav-2", True)
    bus.inject_liveliness("uav-2", False)
    seen: list[tuple[str, bool]] = []
    with bus.on_liveliness(lambda u, a: seen.append((u, a))):
        bus.inject_liveliness("uav-3", True)
    bus.inject_liveliness("uav-4", True)
    assert seen == [("uav-1", True), ("uav-3", True)]


def test_callback_list_is_safe_under_concurrent_add_and_call() -> None:
    calls = CallbackList("test")
    counter = [0]
    lock = threading.Lock()

    def cb(_: object) -> None:
        with lock:
            counter[0] += 1

    regs = [calls.add(cb) for _ in range(10)]

    def caller() -> None:
        for _ in range(200):
            calls.call(None)

    threads = [threading.Thread(target=caller) for _ in range(4)]
    for t in threads:
        t.start()
    for r in regs[:5]:
        r.cancel()
    for t in threads:
        t.join(timeout=10)
    assert len(calls) == 5
    assert 4 * 200 * 5 <= counter[0] <= 4 * 200 * 10
