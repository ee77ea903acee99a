"""The ground station's one seam for I/O (DESIGN §1, §4; the shape of httpx's transports).

Everything the formation manager and the fleet registry learn from, or tell to, the fleet
goes through a :class:`Bus`:

* ``send_command(uav_id, command, timeout_s)``: one request/reply round (a Zenoh ``get`` on
  ``{prefix}/uav/{uav_id}/cmd``, docs/wire.md §7). Returns the agent's
  :class:`~protocol.CommandReply` (an ack, or a refusal with its reason) or a
  :class:`BusError` when there was no usable reply. It never retries: retrying with the same
  ``command_id`` is the caller's policy (:mod:`server.fleet.commands`).
* ``publish_event(event)``: a :class:`~protocol.GcsEvent` on ``{prefix}/gcs/events``.
* ``on_state(callback)`` / ``on_states(callback)`` / ``on_liveliness(callback)``: register for
  every decoded :class:`~protocol.UavState` (one at a time, or in the batches they arrive in)
  and for liveliness changes ``(uav_id, alive)``. Callbacks may run on a thread the bus owns
  (Zenoh's, or a relay reader's), so they must be quick and thread-safe: hand the data over
  through a queue (:class:`server.fleet.inbox.BusInbox`). Each registration returns a
  :class:`Registration`; ``cancel()`` it (or use it as a context manager) so nothing leaks.
  A new liveliness callback is first told about every UAV the bus knows to be alive.
* ``on_target_state(callback)``: every decoded :class:`~protocol.TargetState` published on
  ``{prefix}/target/{target_id}/state`` (the target's *measured* track; the mission spec's track is
  the nominal one). Same threading rules as the state callbacks.

The two state registrations alone are a :class:`StateSource`: the bus is one, and so is each
ground-station ingest (:mod:`server.ingest.source`: its own subscriber, or the states relayed by
the storage worker), which a bus can take its states from. :class:`StateCallbacks` holds the
registrations of a source and delivers to them.

Implementations: :class:`server.bus.zenoh_bus.ZenohBus` (real Zenoh) and
:class:`server.bus.memory_bus.InMemoryBus` (scripted replies, for unit tests of the logic).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Protocol

from protocol import Command, CommandReply, GcsEvent, TargetState, UavState
from protocol.command_client import AttemptFailed as BusError

__all__ = [
    "Bus",
    "BusError",
    "CallbackList",
    "LivelinessCallback",
    "Registration",
    "StateCallback",
    "StateCallbacks",
    "StateSource",
    "StatesCallback",
    "TargetStateCallback",
]

log = logging.getLogger("skyring.server.bus")

StateCallback = Callable[[UavState], None]
"""Called with every decoded UAV state (possibly on a bus-owned thread)."""
StatesCallback = Callable[[Sequence[UavState]], None]
"""Called with decoded UAV states received together, in arrival order (possibly on a bus-owned thread)."""
TargetStateCallback = Callable[[TargetState], None]
"""Called with every decoded target state (possibly on a bus-owned thread)."""
LivelinessCallback = Callable[[str, bool], None]
"""Called with ``(uav_id, alive)`` when a liveliness token appears (True) or goes (False)."""


class StateSource(Protocol):
    """Where decoded UAV states come from (module docstring): a bus, or a ground-station ingest."""

    def on_state(self, callback: StateCallback) -> Registration:
        """Call ``callback`` with every UAV state from now on."""
        ...

    def on_states(self, callback: StatesCallback) -> Registration:
        """Call ``callback`` with every batch of UAV states from now on (a batch may hold one)."""
        ...


class Bus(StateSource, Protocol):
    """What the ground-station logic needs from the network (module docstring)."""

    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        """One attempt to deliver ``command`` to ``uav_id``, waiting at most ``timeout_s`` wall seconds."""
        ...

    def publish_event(self, event: GcsEvent) -> None:
        """Publish a ground-station event to everyone; never raises for a network problem."""
        ...

    def on_liveliness(self, callback: LivelinessCallback) -> Registration:
        """Call ``callback(uav_id, alive)`` for every UAV alive now and for every later change."""
        ...

    def on_target_state(self, callback: TargetStateCallback) -> Registration:
        """Call ``callback`` with every target state (measured track) from now on."""
        ...


class Registration:
    """A callback registration; :meth:`cancel` (idempotent) or leave the ``with`` block to end it."""

    def __init__(self, cancel: Callable[[], None]) -> None:
        self._cancel: Callable[[], None] | None = cancel

    def cancel(self) -> None:
        """Stop calling the callback. Calling it again does nothing."""
        cancel, self._cancel = self._cancel, None
        if cancel is not None:
            cancel()

    @property
    def active(self) -> bool:
        """True until cancelled."""
        return self._cancel is not None

    def __enter__(self) -> Registration:
        return self

    def __exit__(self, *exc: object) -> None:
        self.cancel()


class CallbackList:
    """Thread-safe list of callbacks: add/remove under a lock, call a snapshot outside it.

    A callback that raises is logged and skipped: an error in one consumer must never reach
    the bus's thread or stop the others.
    """

    def __init__(self, what: str) -> None:
        self._what = what
        self._lock = threading.Lock()
        self._callbacks: tuple[Callable[..., None], ...] = ()

    def add(self, callback: Callable[..., None]) -> Registration:
        """Register ``callback``; the registration removes exactly this one."""
        with self._lock:
            self._callbacks = (*self._callbacks, callback)

        def remove() -> None:
            with self._lock:
                items = list(self._callbacks)
                if callback in items:
                    items.remove(callback)
                self._callbacks = tuple(items)

        return Registration(remove)

    def __len__(self) -> int:
        with self._lock:
            return len(self._callbacks)

    def call(self, *args: object) -> None:
        """Call every callback registered now with ``args``."""
        with self._lock:
            callbacks = self._callbacks
        for cb in callbacks:
            try:
                cb(*args)
            except Exception:  # a consumer's bug must not reach the bus thread or stop the others
                log.exception("%s callback failed", self._what)


class StateCallbacks:
    """The state registrations of a :class:`StateSource`; :meth:`deliver` calls them (thread-safe).

    Per-state callbacks get the states of a batch one by one; a callback that raises is logged and
    skipped (for that state), as in :class:`CallbackList`.
    """

    def __init__(self) -> None:
        self._callbacks = CallbackList("state")

    def on_state(self, callback: StateCallback) -> Registration:
        """Register ``callback`` for every state, one at a time."""

        def each(states: Sequence[UavState]) -> None:
            for state in states:
                try:
                    callback(state)
                except Exception:  # as CallbackList: a consumer's bug must not stop the batch
                    log.exception("state callback failed")

        return self._callbacks.add(each)

    def on_states(self, callback: StatesCallback) -> Registration:
        """Register ``callback`` for every batch."""
        return self._callbacks.add(callback)

    def deliver(self, states: Sequence[UavState]) -> None:
        """Hand ``states`` (received together) to every callback registered now."""
        self._callbacks.call(states)

    def __len__(self) -> int:
        return len(self._callbacks)
