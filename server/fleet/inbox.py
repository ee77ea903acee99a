"""Hand bus callbacks (Zenoh threads) over to the thread that owns the registry (DESIGN §9, docs/wire.md §5).

:class:`BusInbox` registers on a :class:`~server.bus.base.Bus`; its callbacks only take a lock,
stamp the receipt times and store. The owner calls :meth:`BusInbox.drain_into` from its own
thread to apply everything to a :class:`~server.fleet.registry.FleetRegistry` in one batch.

Bounded by construction: states are coalesced to the newest per UAV (the registry needs only
the latest sample and its receipt time, one stamp shared by the batch it came in;
:attr:`BusInbox.coalesced` counts the older ones replaced), and liveliness changes are kept in
arrival order in a bounded deque (the oldest are dropped and counted in :attr:`BusInbox.dropped`
if the owner stops draining). Each item
keeps its receipt time, so the order in which a batch is applied does not change the link
states: the registry keeps the newest receipt time, and a deleted token stays lost until the
token appears again, whatever samples of that UAV are still queued.

Given the station's gate (:class:`~server.ingest.states.Gate`), a drain also hands the registry the
states it quarantined (:meth:`~server.fleet.registry.FleetRegistry.observe_implausible`); a state
of a UAV the registry does not admit (no token, not expected) is dropped there and counted.
"""

from __future__ import annotations

import itertools
import operator
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from protocol import UavState
from server.bus.base import Bus, Registration
from server.clock import Clock, SystemClock
from server.fleet.registry import FleetRegistry
from server.ingest.states import Gate

__all__ = ["BusInbox", "DrainStats"]


_UAV_ID = operator.attrgetter("uav_id")


@dataclass(frozen=True)
class _Alive:
    uav_id: str
    alive: bool
    mono_s: float
    wall_ns: int


@dataclass(frozen=True)
class DrainStats:
    """What one :meth:`BusInbox.drain_into` applied."""

    states: int
    liveliness: int


class BusInbox:
    """Thread-safe handover from bus callbacks to one consumer (module docstring).

    ``clock`` stamps receipt times on the callback's thread; ``max_liveliness`` bounds the
    queue of liveliness changes. Use as a context manager, or :meth:`close`, to unregister.
    """

    def __init__(
        self, bus: Bus, *, clock: Clock | None = None, max_liveliness: int = 100_000, gate: Gate | None = None
    ) -> None:
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.gate = gate
        self._lock = threading.Lock()
        self._states: dict[str, tuple[UavState, tuple[float, int]]] = {}  # uav_id -> (state, its batch's stamp)
        self._alive: deque[_Alive] = deque()
        self._max_alive = max_liveliness
        self.coalesced = 0
        """States replaced by a newer one of the same UAV before a drain."""
        self.dropped = 0
        """Liveliness changes dropped because the queue was full."""
        self._registrations: list[Registration] = [bus.on_states(self.on_states), bus.on_liveliness(self._on_alive)]

    def on_states(self, states: Sequence[UavState]) -> None:
        """States received together (one lock, one receipt time): the bus's batch callback."""
        clock = self.clock
        stamp = (clock.monotonic_s(), clock.wall_ns())  # one receipt time, shared by the batch
        with self._lock:
            pending = self._states  # read under the lock: drain_into swaps it
            before = len(pending)
            stamped = zip(states, itertools.repeat(stamp, len(states)), strict=True)
            pending.update(zip(map(_UAV_ID, states), stamped, strict=True))  # C passes, no per-state call
            self.coalesced += len(states) - (len(pending) - before)

    def _on_alive(self, uav_id: str, alive: bool) -> None:
        item = _Alive(uav_id, alive, self.clock.monotonic_s(), self.clock.wall_ns())
        with self._lock:
            if len(self._alive) >= self._max_alive:
                self._alive.popleft()
                self.dropped += 1
            self._alive.append(item)

    def drain_into(self, registry: FleetRegistry) -> DrainStats:
        """Apply everything received since the last drain to ``registry``."""
        with self._lock:
            states, self._states = self._states, {}
            alive, self._alive = self._alive, deque()
        for change in alive:  # first: a token heard in this drain admits its UAV's states
            if change.alive:
                registry.observe_liveliness(change.uav_id, True, mono_s=change.mono_s, wall_ns=change.wall_ns)
        registry.observe_admitted(states.values())
        for change in alive:
            registry.observe_liveliness(change.uav_id, change.alive, mono_s=change.mono_s, wall_ns=change.wall_ns)
        if self.gate is not None:
            for uav_id, (count, kind) in self.gate.take_quarantined().items():
                registry.observe_implausible(uav_id, count, kind)
        return DrainStats(len(states), len(alive))

    def close(self) -> None:
        """Unregister from the bus (idempotent)."""
        for reg in self._registrations:
            reg.cancel()

    def __enter__(self) -> BusInbox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
