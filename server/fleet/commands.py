"""Fleet commands with retries and a result per UAV (DESIGN §4 commands, docs/wire.md §7).

:class:`CommandSender` delivers one :class:`~protocol.Command` per UAV through a
:class:`~server.bus.base.Bus`. A UAV that does not answer is retried with **the same**
``command_id`` (agents answer a repeated id with their first reply and do not act twice),
up to ``policy.attempts`` attempts of ``policy.timeout_s`` each. A refusal is final.
Commands to different UAVs run in parallel (a small thread pool), so one silent UAV costs
the batch at most ``attempts * (timeout_s + retry_delay_s)`` of wall time and cannot fail
the others: every UAV gets its own :class:`UavResult`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias

from protocol import Command, CommandOp, CommandReply, UavMode
from server.bus.base import Bus

__all__ = ["CommandPolicy", "CommandSender", "Outcome", "UavResult"]

Outcome: TypeAlias = Literal["ok", "refused", "no_reply"]


@dataclass(frozen=True)
class UavResult:
    """How one UAV answered one command (after retries)."""

    uav_id: str
    op: CommandOp
    outcome: Outcome
    reason: str
    """Empty for ``ok``; the agent's refusal, or why no reply came."""
    command_id: str
    attempts: int
    mode: UavMode | None = None
    """The UAV's mode from its reply (None without one)."""
    stamp_ns: int | None = None
    """The reply's stamp (the agent's wall clock, UNIX ns; None without a reply)."""

    @property
    def ok(self) -> bool:
        return self.outcome == "ok"

    def as_detail(self) -> dict[str, Any]:
        """JSON-ready form for event details."""
        return {
            "op": self.op,
            "outcome": self.outcome,
            "reason": self.reason,
            "command_id": self.command_id,
            "attempts": self.attempts,
            "mode": self.mode,
        }


@dataclass(frozen=True)
class CommandPolicy:
    """``timeout_s`` per attempt (wall s), ``attempts`` (>= 1), ``retry_delay_s`` between attempts,
    ``max_parallel`` UAVs commanded at once."""

    timeout_s: float = 2.0
    attempts: int = 3
    retry_delay_s: float = 0.2
    max_parallel: int = 16

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"timeout_s must be finite and > 0, got {self.timeout_s}")
        if self.attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {self.attempts}")
        if not (math.isfinite(self.retry_delay_s) and self.retry_delay_s >= 0):
            raise ValueError(f"retry_delay_s must be finite and >= 0, got {self.retry_delay_s}")
        if self.max_parallel < 1:
            raise ValueError(f"max_parallel must be >= 1, got {self.max_parallel}")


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
        p = self.policy
        last = "no reply"
        for attempt in range(1, p.attempts + 1):
            answer = self.bus.send_command(uav_id, command, p.timeout_s)
            if isinstance(answer, CommandReply):
                return _from_reply(uav_id, command, answer, attempt)
            last = answer.reason
            if not answer.retry:
                return UavResult(uav_id, command.op, "refused", last, command.command_id, attempt)
            if attempt < p.attempts and p.retry_delay_s > 0:
                self._sleep(p.retry_delay_s)
        return UavResult(uav_id, command.op, "no_reply", last, command.command_id, p.attempts)

    def send_all(self, commands: Mapping[str, Command]) -> dict[str, UavResult]:
        """One command per UAV, in parallel; a result for every UAV, in the mapping's order."""
        if not commands:
            return {}
        if len(commands) == 1:
            ((uav_id, cmd),) = commands.items()
            return {uav_id: self.send(uav_id, cmd)}
        workers = min(len(commands), self.policy.max_parallel)
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="skyring-cmd") as pool:
            futures = {uav_id: pool.submit(self.send, uav_id, cmd) for uav_id, cmd in commands.items()}
            return {uav_id: f.result() for uav_id, f in futures.items()}


def _from_reply(uav_id: str, command: Command, reply: CommandReply, attempts: int) -> UavResult:
    outcome: Outcome = "ok" if reply.ok else "refused"
    return UavResult(
        uav_id, command.op, outcome, reply.reason, command.command_id, attempts, reply.mode, reply.stamp_ns
    )
