"""Fleet commands with retries and a result per UAV (DESIGN §4 commands, docs/wire.md §7).

:class:`CommandSender` delivers one :class:`~protocol.Command` per UAV through a
:class:`~server.bus.base.Bus` with the shared command client's policy
(:mod:`protocol.command_client`): a UAV that does not answer is retried with **the same**
``command_id`` (agents answer a repeated id with their first reply and do not act twice), up to
``policy.attempts`` attempts of ``policy.timeout_s`` each; a refusal is final. Commands to
different UAVs run in parallel (a small thread pool), so one silent UAV costs the batch at most
``attempts * (timeout_s + retry_delay_s)`` of wall time and cannot fail the others: every UAV
gets its own :class:`UavResult`.

Order per UAV: commands are sent from more than one thread (the operations' sender threads,
:class:`~server.formation.ops.OpRunner`, and the :class:`~server.formation.dispatch.Dispatcher` that
sends gap refreshes, neither holding the manager up), and agents do not compare plan versions,
so each attempt holds its UAV's lock: two commands to one UAV never overlap, and a command sent
with ``still_valid`` (e.g. "the plan it carries is still the mission's") is checked again under
that lock before every attempt, so one that a newer plan overtook is not sent after it (its
result: ``refused``, :data:`SUPERSEDED`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping

from protocol import Command, CommandReply
from protocol.command_client import AttemptFailed, CommandPolicy, Outcome, UavResult, deliver, deliver_all
from server.bus.base import Bus

__all__ = ["SUPERSEDED", "CommandPolicy", "CommandSender", "Outcome", "UavResult"]

SUPERSEDED = "not sent: superseded by a newer plan"
"""The reason of a command whose ``still_valid`` turned false before it was sent."""


class CommandSender:
    """Sends commands per :class:`CommandPolicy`; ``sleep`` waits between attempts (injectable)."""

    def __init__(
        self, bus: Bus, policy: CommandPolicy | None = None, *, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        self.bus = bus
        self.policy = policy if policy is not None else CommandPolicy()
        self._sleep = sleep
        self._locks: dict[str, threading.Lock] = {}
        self._locks_lock = threading.Lock()

    def send(self, uav_id: str, command: Command, *, still_valid: Callable[[], bool] | None = None) -> UavResult:
        """Deliver ``command`` to ``uav_id``: retried on no reply (same command_id), final on a reply."""
        return deliver(self._attempt_of(still_valid), uav_id, command, self.policy, sleep=self._sleep)

    def send_all(
        self, commands: Mapping[str, Command], *, still_valid: Callable[[], bool] | None = None
    ) -> dict[str, UavResult]:
        """One command per UAV, in parallel; a result for every UAV, in the mapping's order."""
        return deliver_all(self._attempt_of(still_valid), commands, self.policy, sleep=self._sleep)

    def _lock(self, uav_id: str) -> threading.Lock:
        with self._locks_lock:
            lock = self._locks.get(uav_id)
            if lock is None:
                lock = self._locks[uav_id] = threading.Lock()
            return lock

    def _attempt_of(
        self, still_valid: Callable[[], bool] | None
    ) -> Callable[[str, Command, float], CommandReply | AttemptFailed]:
        def attempt(uav_id: str, command: Command, timeout_s: float) -> CommandReply | AttemptFailed:
            with self._lock(uav_id):
                if still_valid is not None and not still_valid():
                    return AttemptFailed(SUPERSEDED, retry=False)
                return self.bus.send_command(uav_id, command, timeout_s)

        return attempt
