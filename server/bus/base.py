"""The ground station's one seam for I/O (DESIGN §1, §4; the shape of httpx's transports).

Everything the formation manager and the fleet registry learn from, or tell to, the fleet
goes through a :class:`Bus`:

* ``send_command(uav_id, command, timeout_s)``: one request/reply round (a Zenoh ``get`` on
  ``{prefix}/uav/{uav_id}/cmd``, docs/wire.md §7). Returns the agent's
  :class:`~protocol.CommandReply` (an ack, or a refusal with its reason) or a
  :class:`BusError` when there was no usable reply. It never retries: retrying with the same
  ``command_id`` is the caller's policy (:mod:`server.fleet.commands`).
* ``publish_event(event)``: a :class:`~protocol.GcsEvent` on ``{prefix}/gcs/events``.
* ``on_state(callback)`` / ``on_liveliness(callback)``: register for every decoded
  :class:`~protocol.UavState` and for liveliness changes ``(uav_id, alive)``. Callbacks may
  run on a thread the bus owns (Zenoh's), so they must be quick and thread-safe: hand the
  data over through a queue (:class:`server.fleet.inbox.BusInbox`). Each registration returns a
  :class:`Registration`; ``cancel()`` it (or use it as a context manager) so nothing leaks.
  A new liveliness callback is first told about every UAV the bus knows to be alive.

Implementations: :class:`server.bus.zenoh_bus.ZenohBus` (real Zenoh) and
:class:`server.bus.memory_bus.InMemoryBus` (scripted replies, for unit tests of the logic).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Protocol

from protocol import Command, CommandReply, GcsEvent, UavState
from protocol.command_client import AttemptFailed as BusError

__all__ = [
    "Bus",
    "BusError",
    "CallbackList",
    "LivelinessCallback",
    "Registration",
    "StateCallback",
]

log = logging.getLogger("skyring.server.bus")

StateCallback = Callable[[UavState], None]
"""Called with every decoded UAV state (possibly on a bus-owned thread)."""
LivelinessCallback = Callable[[str, bool], None]
"""Called with ``(uav_id, alive)`` when a liveliness token appears (True) or goes (False)."""


class Bus(Protocol):
    """What the ground-station logic needs from the network (module docstring)."""

    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        """One attempt to deliver ``command`` to ``uav_id``, waiting at most ``timeout_s`` wall seconds."""
        ...

    def publish_event(self, event: GcsEvent) -> None:
        """Publish a ground-station event to everyone; never raises for a network problem."""
        ...

    def on_state(self, callback: StateCallback) -> Registration:
        """Call ``callback`` with every UAV state from now on."""
        ...

    def on_liveliness(self, callback: LivelinessCallback) -> Registration:
        """Call ``callback(uav_id, alive)`` for every UAV alive now and for every later change."""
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
