"""Per-UAV order of commands sent from several threads (server/fleet/commands.py, issue 16 target 2)."""

from __future__ import annotations

import threading

from protocol import Command, CommandReply
from server.bus.base import BusError
from server.bus.memory_bus import InMemoryBus
from server.fleet.commands import SUPERSEDED, CommandPolicy, CommandSender


def _hold(command_id: str) -> Command:
    return Command(op="hold", command_id=command_id, stamp_ns=1_700_000_000_000_000_000, t_s=0.0, mission_id="m1")


class GatedBus(InMemoryBus):
    """Sits on the first command to ``uav-1`` until released; counts commands in flight per UAV."""

    def __init__(self) -> None:
        super().__init__()
        self.entered = threading.Event()
        self.release = threading.Event()
        self.in_flight: dict[str, int] = {}
        self.max_in_flight: dict[str, int] = {}
        self._count = threading.Lock()

    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        with self._count:
            n = self.in_flight[uav_id] = self.in_flight.get(uav_id, 0) + 1
            self.max_in_flight[uav_id] = max(self.max_in_flight.get(uav_id, 0), n)
        try:
            if command.command_id == "first":
                self.entered.set()
                assert self.release.wait(30.0)
            return super().send_command(uav_id, command, timeout_s)
        finally:
            with self._count:
                self.in_flight[uav_id] -= 1


def test_two_threads_commanding_one_uav_never_overlap_and_keep_their_order() -> None:
    bus = GatedBus()
    sender = CommandSender(bus, CommandPolicy(timeout_s=1.0, attempts=1), sleep=lambda _: None)
    first = threading.Thread(target=sender.send, args=("uav-1", _hold("first")))
    first.start()
    assert bus.entered.wait(10.0)
    second = threading.Thread(target=sender.send_all, args=({"uav-1": _hold("second"), "uav-2": _hold("other")},))
    second.start()
    second.join(0.3)
    assert [c.command_id for c in bus.sent_to("uav-2")] == ["other"]  # another UAV does not wait
    assert [c.command_id for c in bus.sent_to("uav-1")] == []  # uav-1's second command waits its turn
    bus.release.set()
    first.join(10.0)
    second.join(10.0)
    assert [c.command_id for c in bus.sent_to("uav-1")] == ["first", "second"]
    assert bus.max_in_flight == {"uav-1": 1, "uav-2": 1}


def test_a_command_that_became_invalid_is_not_sent_and_says_why() -> None:
    bus = InMemoryBus()
    sender = CommandSender(bus, CommandPolicy(timeout_s=1.0, attempts=3), sleep=lambda _: None)
    results = sender.send_all({"uav-1": _hold("c1"), "uav-2": _hold("c2")}, still_valid=lambda: False)
    assert bus.sent == []
    assert {u: (r.outcome, r.reason, r.attempts) for u, r in results.items()} == {
        "uav-1": ("refused", SUPERSEDED, 1),
        "uav-2": ("refused", SUPERSEDED, 1),
    }
    assert sender.send("uav-1", _hold("c3"), still_valid=lambda: True).ok


def test_validity_is_checked_again_before_each_retry() -> None:
    bus = InMemoryBus()
    bus.disconnect("uav-1")
    checks = iter([True, False])
    sender = CommandSender(bus, CommandPolicy(timeout_s=1.0, attempts=3), sleep=lambda _: None)
    r = sender.send("uav-1", _hold("c1"), still_valid=lambda: next(checks))
    assert len(bus.sent) == 1 and (r.outcome, r.reason, r.attempts) == ("refused", SUPERSEDED, 2)
