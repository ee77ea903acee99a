"""Fleet commands with retries and a result per UAV (DESIGN §4 commands, docs/wire.md §7).

:class:`CommandSender` delivers one :class:`~protocol.Command` per UAV through a
:class:`~server.bus.base.Bus` with the shared command client's policy
(:mod:`protocol.command_client`): a UAV that does not answer is retried with **the same**
``command_id`` (agents answer a repeated id with their first reply and do not act twice), up to
``policy.attempts`` attempts of ``policy.timeout_s`` each; a refusal is final. Commands to
different UAVs run in parallel (a small thread pool), so one silent UAV costs the batch at most
``attempts * (timeout_s + retry_delay_s)`` of wall time and cannot fail the others: every UAV
gets its own :class:`UavResult`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

from protocol import Command
from protocol.command_client import CommandPolicy, Outcome, UavResult, deliver, deliver_all
from server.bus.base import Bus

__all__ = ["CommandPolicy", "CommandSender", "Outcome", "UavResult"]


class CommandSender:
    """Sends commands per :class:`CommandPolicy`; ``sleep`` waits between attempts (injectable)."""

    def __init__(
        self, bus: Bus, policy: CommandPolicy | None = None, *, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        self.bus = bus
        self.policy = policy if policy is not None else CommandPolicy()
        self._sleep = sleep

    def send(self, uav_id: str, command: Command) -> UavResult:
        """Deliver ``command`` to ``uav_id``: retried on no reply (same command_id), final on a reply."""
        return deliver(self.bus.send_command, uav_id, command, self.policy, sleep=self._sleep)

    def send_all(self, commands: Mapping[str, Command]) -> dict[str, UavResult]:
        """One command per UAV, in parallel; a result for every UAV, in the mapping's order."""
        return deliver_all(self.bus.send_command, commands, self.policy, sleep=self._sleep)
