"""The command client: one :class:`~protocol.Command` per UAV, retried, a result per UAV (DESIGN §4, docs/wire.md §7).

Both senders of commands use it: the ground station (:class:`server.fleet.commands.CommandSender`,
through its bus) and ``skyring swarm`` (:func:`uav_agent.swarm.send_command`, on its own Zenoh
session). It has two layers:

* one *attempt* — a callable ``(uav_id, command, timeout_s) -> CommandReply | AttemptFailed``:
  :func:`zenoh_attempt` is the Zenoh one, a ``get`` on ``{prefix}/uav/{uav_id}/cmd`` whose first
  reply wins; an ``ok`` reply must decode as a :class:`~protocol.CommandReply` that echoes the
  command's ``command_id`` and the UAV's id, an error reply (the agent could not decode the
  command) or a reply that does not fit is final (``retry=False``), no reply at all (nothing
  matches the key, or Zenoh's own ``Timeout`` error at the end of the get) is retried;
* the *policy* — :func:`deliver` retries an attempt that got no reply with **the same**
  ``command_id`` (agents answer a repeated id with their first reply and do not act twice), up to
  ``policy.attempts`` attempts of ``policy.timeout_s`` wall seconds with ``policy.retry_delay_s``
  between them; a reply (an ack or a refusal) is final. :func:`deliver_all` commands many UAVs in
  parallel (at most ``policy.max_parallel`` at once), so one silent UAV costs the batch at most
  ``attempts * (timeout_s + retry_delay_s)`` and every UAV gets its own :class:`UavResult`.

:class:`CommandClient` joins the two on a Zenoh session::

    client = CommandClient(session, Keys(), CommandPolicy(timeout_s=2.0, attempts=3))
    result = client.send("uav-1", command)        # UavResult: outcome "ok" | "refused" | "no_reply"
    results = client.send_all({"uav-1": c1, "uav-2": c2})

Imports zenoh and this package only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias

import zenoh

from protocol.codec import ENCODING, DecodeError, EncodeError, decode, encode
from protocol.keys import Keys
from protocol.messages import Command, CommandOp, CommandReply, UavMode
from protocol.zenoh_config import COMMAND_PRIORITY

__all__ = [
    "MALFORMED_REPLY",
    "AttemptFailed",
    "CommandAttempt",
    "CommandClient",
    "CommandPolicy",
    "Outcome",
    "UavResult",
    "deliver",
    "deliver_all",
    "zenoh_attempt",
]

Outcome: TypeAlias = Literal["ok", "refused", "no_reply"]

IMMEDIATE_FRACTION = 0.5
"""A get that ends without a reply before this fraction of its timeout found no queryable at all."""

ZENOH_TIMEOUT = "Timeout"
"""The error reply Zenoh itself gives a get whose matching queryable did not answer within the timeout."""

MALFORMED_REPLY = "malformed reply: "
"""How the reason of an attempt whose reply did not decode as a CommandReply begins (the DecodeError follows)."""


@dataclass(frozen=True)
class AttemptFailed:
    """No usable reply to one attempt; ``reason`` says why in one line (e.g. ``no reply within 2 s``).

    ``retry``: whether sending the same command again may help (False when the agent answered
    with an error, e.g. it could not decode the command, or its reply does not fit the command).
    """

    reason: str
    retry: bool = True


CommandAttempt: TypeAlias = Callable[[str, Command, float], "CommandReply | AttemptFailed"]
"""One attempt ``(uav_id, command, timeout_s)``: the agent's reply, or why there is none; never retries."""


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
    reply: CommandReply | None = None
    """The agent's reply itself (an ack or a refusal; None without one)."""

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


def deliver(
    attempt: CommandAttempt,
    uav_id: str,
    command: Command,
    policy: CommandPolicy,
    *,
    sleep: Callable[[float], None] = time.sleep,
) -> UavResult:
    """Deliver ``command`` to ``uav_id``: retried on no reply (same command_id), final on a reply."""
    last = "no reply"
    for n in range(1, policy.attempts + 1):
        answer = attempt(uav_id, command, policy.timeout_s)
        if isinstance(answer, CommandReply):
            outcome: Outcome = "ok" if answer.ok else "refused"
            return UavResult(
                uav_id, command.op, outcome, answer.reason, command.command_id, n, answer.mode, answer.stamp_ns, answer
            )
        last = answer.reason
        if not answer.retry:
            return UavResult(uav_id, command.op, "refused", last, command.command_id, n)
        if n < policy.attempts and policy.retry_delay_s > 0:
            sleep(policy.retry_delay_s)
    return UavResult(uav_id, command.op, "no_reply", last, command.command_id, policy.attempts)


def deliver_all(
    attempt: CommandAttempt,
    commands: Mapping[str, Command],
    policy: CommandPolicy,
    *,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, UavResult]:
    """One command per UAV, in parallel; a result for every UAV, in the mapping's order."""
    if not commands:
        return {}
    if len(commands) == 1:
        ((uav_id, cmd),) = commands.items()
        return {uav_id: deliver(attempt, uav_id, cmd, policy, sleep=sleep)}
    workers = min(len(commands), policy.max_parallel)
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="skyring-cmd") as pool:
        futures = {
            uav_id: pool.submit(deliver, attempt, uav_id, cmd, policy, sleep=sleep) for uav_id, cmd in commands.items()
        }
        return {uav_id: f.result() for uav_id, f in futures.items()}


def zenoh_attempt(
    session: zenoh.Session, keys: Keys, uav_id: str, command: Command, timeout_s: float
) -> CommandReply | AttemptFailed:
    """One ``get`` on the UAV's command key (module docstring); the agent's reply or why there is none."""
    key = keys.uav_cmd(uav_id)
    try:
        payload = encode(command)
    except EncodeError as e:
        return AttemptFailed(f"command not sent: {e.reason}", retry=False)
    start = time.monotonic()
    try:
        for reply in session.get(key, payload=payload, encoding=ENCODING, timeout=timeout_s, priority=COMMAND_PRIORITY):
            if reply.ok is not None:
                return _checked_reply(reply.ok.payload.to_bytes(), uav_id, command.command_id)
            err = reply.err
            text = err.payload.to_bytes().decode(errors="replace") if err is not None else "?"
            if text == ZENOH_TIMEOUT and time.monotonic() - start >= IMMEDIATE_FRACTION * timeout_s:
                break  # Zenoh's own end of a get whose queryable never answered: no reply, retried
            return AttemptFailed(f"error reply: {text}", retry=False)
    except zenoh.ZError as e:
        return AttemptFailed(f"zenoh error: {str(e).strip().splitlines()[0] if str(e).strip() else e!r}")
    if time.monotonic() - start < IMMEDIATE_FRACTION * timeout_s:
        return AttemptFailed(f"no reply: nothing answers on {key}")
    return AttemptFailed(f"no reply within {timeout_s:g} s")


def _checked_reply(data: bytes, uav_id: str, command_id: str) -> CommandReply | AttemptFailed:
    """Decode an agent's reply and check that it answers this command from this UAV."""
    try:
        reply = decode(data, CommandReply)
    except DecodeError as e:
        return AttemptFailed(f"{MALFORMED_REPLY}{e.reason}", retry=False)
    if reply.command_id != command_id:
        return AttemptFailed(f"reply is for command {reply.command_id!r}, not {command_id!r}", retry=False)
    if reply.uav_id != uav_id:
        return AttemptFailed(f"reply comes from {reply.uav_id!r}, not {uav_id!r}", retry=False)
    return reply


class CommandClient:
    """Commands over one Zenoh session per :class:`CommandPolicy`; ``sleep`` waits between attempts."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        policy: CommandPolicy | None = None,
        *,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.session = session
        self.keys = keys
        self.policy = policy if policy is not None else CommandPolicy()
        self._sleep = sleep

    def attempt(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | AttemptFailed:
        """One attempt, no retry (:func:`zenoh_attempt`)."""
        return zenoh_attempt(self.session, self.keys, uav_id, command, timeout_s)

    def send(self, uav_id: str, command: Command) -> UavResult:
        """Deliver ``command`` to ``uav_id`` with the policy's retries (:func:`deliver`)."""
        return deliver(self.attempt, uav_id, command, self.policy, sleep=self._sleep)

    def send_all(self, commands: Mapping[str, Command]) -> dict[str, UavResult]:
        """One command per UAV, in parallel (:func:`deliver_all`)."""
        return deliver_all(self.attempt, commands, self.policy, sleep=self._sleep)
