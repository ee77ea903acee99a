"""An in-process :class:`~server.bus.base.Bus` with scripted agents, for unit tests of the logic.

Each UAV answers commands according to a script of :data:`Step` values:

* :class:`Ack` — the agent acts and acknowledges (``mode`` after the command: given, or the
  mode the agent's mode machine would reach, :data:`ACK_MODE`);
* :class:`Refuse` — the agent refuses with ``reason`` (mode unchanged);
* :class:`Silent` — no reply: the attempt ends with ``BusError("no reply within T s")``
  without waiting (a test's clock need not move);
* :class:`LostReply` — the agent acts but its reply is lost: the attempt is a ``BusError``,
  and a retry with the same ``command_id`` gets the first reply, as a real agent does
  (docs/wire.md §7, commands are idempotent by ``command_id``).

One-shot steps queued with :meth:`InMemoryBus.queue` are used first, in order; then the
standing behaviour set with :meth:`InMemoryBus.behave` (per UAV and op, per UAV, or the
bus default, which is :class:`Ack`). A UAV that is not :meth:`connected` is silent whatever its
script. Every attempt is recorded in :attr:`InMemoryBus.sent`. States and liveliness changes
are injected with :meth:`InMemoryBus.inject_state` (one; :meth:`InMemoryBus.inject_states`: a
batch received together) / :meth:`InMemoryBus.inject_liveliness` and delivered synchronously
on the caller's thread. Thread-safe.
"""

from __future__ import annotations

import threading
from collections import defaultdict, deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, TypeAlias

from protocol import Command, CommandReply, GcsEvent, TargetState, UavMode, UavState
from server.bus.base import (
    BusError,
    CallbackList,
    LivelinessCallback,
    Registration,
    StateCallback,
    StateCallbacks,
    StatesCallback,
    TargetStateCallback,
)

__all__ = ["ACK_MODE", "Ack", "InMemoryBus", "LostReply", "Refuse", "SentCommand", "Silent", "Step"]

ACK_MODE: Final[dict[str, UavMode]] = {
    "assign": "assigned",
    "start": "tracking",
    "hold": "hold",
    "resume": "tracking",
    "return": "return",
    "release": "released",
    "abort": "return",
}
"""Mode reported in an :class:`Ack` that does not name one (the agent's mode machine, docs/agents.md)."""


@dataclass(frozen=True)
class Ack:
    """Act and acknowledge; ``mode`` after the command (default :data:`ACK_MODE`)."""

    mode: UavMode | None = None


@dataclass(frozen=True)
class Refuse:
    """Refuse with a non-empty ``reason``."""

    reason: str
    mode: UavMode = "idle"


@dataclass(frozen=True)
class Silent:
    """Do not answer (the agent is gone, or the reply never arrives)."""


@dataclass(frozen=True)
class LostReply:
    """Act (remember the reply) but lose it: a retry with the same command_id gets it."""

    mode: UavMode | None = None


Step: TypeAlias = Ack | Refuse | Silent | LostReply


@dataclass(frozen=True)
class SentCommand:
    """One delivery attempt seen by the bus."""

    uav_id: str
    command: Command
    timeout_s: float


class InMemoryBus:
    """:class:`~server.bus.base.Bus` with scripted agents (module docstring)."""

    def __init__(self, *, default: Step | None = None) -> None:
        self._lock = threading.Lock()
        self._default: Step = default if default is not None else Ack()
        self._standing: dict[tuple[str, str | None], Step] = {}
        self._queued: dict[str, deque[Step]] = defaultdict(deque)
        self._handled: dict[tuple[str, str], CommandReply] = {}
        self._disconnected: set[str] = set()
        self._states = StateCallbacks()
        self._liveliness = CallbackList("liveliness")
        self._targets = CallbackList("target state")
        self._alive: set[str] = set()
        self.sent: list[SentCommand] = []
        """Every attempt, in arrival order."""
        self.events: list[GcsEvent] = []
        """Every published event, in order."""

    # -- scripting --------------------------------------------------------------------------
    def behave(self, uav_id: str, step: Step, *, op: str | None = None) -> None:
        """Standing behaviour of ``uav_id`` for ``op`` (or for every op when ``op`` is None)."""
        with self._lock:
            self._standing[(uav_id, op)] = step

    def queue(self, uav_id: str, *steps: Step) -> None:
        """One-shot steps for the next attempts to ``uav_id`` (before the standing behaviour)."""
        with self._lock:
            self._queued[uav_id].extend(steps)

    def disconnect(self, uav_id: str) -> None:
        """Make ``uav_id`` unreachable (silent); its liveliness is not changed (see :meth:`inject_liveliness`)."""
        with self._lock:
            self._disconnected.add(uav_id)

    def connect(self, uav_id: str) -> None:
        """Undo :meth:`disconnect`."""
        with self._lock:
            self._disconnected.discard(uav_id)

    def sent_to(self, uav_id: str, op: str | None = None) -> list[Command]:
        """Commands attempted to ``uav_id`` (optionally only ``op``), retries included."""
        with self._lock:
            return [s.command for s in self.sent if s.uav_id == uav_id and (op is None or s.command.op == op)]

    # -- Bus --------------------------------------------------------------------------------
    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        """Answer per the UAV's script; a repeated ``command_id`` gets the first reply again."""
        with self._lock:
            self.sent.append(SentCommand(uav_id, command, timeout_s))
            if uav_id in self._disconnected:
                return BusError(f"no reply within {timeout_s:g} s")
            first = self._handled.get((uav_id, command.command_id))
            if first is not None:
                return first
            queued = self._queued.get(uav_id)
            if queued:
                step = queued.popleft()
            else:
                step = self._standing.get((uav_id, command.op), self._standing.get((uav_id, None), self._default))
            if isinstance(step, Silent):
                return BusError(f"no reply within {timeout_s:g} s")
            if isinstance(step, Refuse):
                reply = self._reply(uav_id, command, ok=False, reason=step.reason, mode=step.mode)
            else:
                reply = self._reply(uav_id, command, ok=True, reason="", mode=step.mode or ACK_MODE[command.op])
            self._handled[(uav_id, command.command_id)] = reply
            if isinstance(step, LostReply):
                return BusError(f"no reply within {timeout_s:g} s")
            return reply

    def publish_event(self, event: GcsEvent) -> None:
        with self._lock:
            self.events.append(event)

    def on_state(self, callback: StateCallback) -> Registration:
        return self._states.on_state(callback)

    def on_states(self, callback: StatesCallback) -> Registration:
        return self._states.on_states(callback)

    def on_liveliness(self, callback: LivelinessCallback) -> Registration:
        with self._lock:
            alive = sorted(self._alive)
        for uav_id in alive:
            callback(uav_id, True)
        return self._liveliness.add(callback)

    def on_target_state(self, callback: TargetStateCallback) -> Registration:
        return self._targets.add(callback)

    # -- injection --------------------------------------------------------------------------
    def inject_target_state(self, state: TargetState) -> None:
        """Deliver a target's measured state to every target-state callback (synchronously)."""
        self._targets.call(state)

    def inject_state(self, state: UavState) -> None:
        """Deliver ``state`` to every state callback (synchronously)."""
        self._states.deliver((state,))

    def inject_states(self, states: Sequence[UavState]) -> None:
        """Deliver ``states`` as one batch received together (synchronously)."""
        self._states.deliver(states)

    def inject_liveliness(self, uav_id: str, alive: bool) -> None:
        """A token of ``uav_id`` appears (True) or goes away (False)."""
        with self._lock:
            if alive:
                self._alive.add(uav_id)
            else:
                self._alive.discard(uav_id)
        self._liveliness.call(uav_id, alive)

    @staticmethod
    def _reply(uav_id: str, command: Command, *, ok: bool, reason: str, mode: UavMode) -> CommandReply:
        return CommandReply(
            command_id=command.command_id,
            uav_id=uav_id,
            ok=ok,
            reason=reason,
            stamp_ns=command.stamp_ns,
            t_s=command.t_s,
            mode=mode,
        )
