"""Telemetry ingest: every decoded UAV state → the batch writer, loss counting, live fan-out buffer (DESIGN §1, §6).

:meth:`Ingest.on_state` is registered on the bus (:meth:`server.bus.base.Bus.on_state`) and runs on
Zenoh's callback thread (:meth:`Ingest.on_states` takes a batch: the storage worker's drain, the
ground station's relay reader), so it does the least it can, under one lock:

* counts the sample (``received``) and checks its ``seq`` against the UAV's previous one:
  a jump forward by k > 1 adds k - 1 to ``gaps`` (samples the network lost before they
  reached the ground station); a ``seq`` at or below the previous one is counted as
  ``out_of_order`` (a duplicate or a restarted agent, which starts again at 0);
* offers the sample to the :class:`~server.store.TelemetryWriter` under the mission the sample
  names: never blocking by default (a full queue is counted there as dropped), or waiting up
  to ``block_s`` for room (the storage worker: back-pressure instead of loss);
* keeps the newest sample per UAV of each mission for the live fan-out
  (:meth:`take_live`, drained every ~100 ms by the WebSocket hub's feeder).

``malformed`` payloads never reach here: the bus counts them (:class:`protocol.MalformedCounter`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

import msgspec

from protocol import UavState
from server.store import TelemetryWriter

__all__ = ["Ingest", "state_sample"]


def state_sample(state: UavState) -> dict[str, Any]:
    """A UAV state as the JSON-ready sample of the API and the WebSocket ``state`` frames."""
    return msgspec.structs.asdict(state)


class Ingest:
    """Bus state callback feeding the writer and the live buffer (module docstring); either may be off."""

    def __init__(
        self, writer: TelemetryWriter | None, *, live: bool = True, count: bool = True, block_s: float = 0.0
    ) -> None:
        self.writer = writer
        """None when storage runs in its own process (:mod:`server.ingest.worker`)."""
        self.block_s = block_s
        """How long :meth:`on_state` may wait for room in the writer's queue (0: never, drop instead)."""
        self.count = count
        """Count samples and seq gaps (off where another process owns the counters)."""
        self.live = live
        """Keep the newest state per UAV of each mission for :meth:`take_live`."""
        self._lock = threading.Lock()
        self._last_seq: dict[str, int] = {}
        self._live: dict[str, dict[str, UavState]] = {}
        self.received = 0
        self.gaps = 0
        self.out_of_order = 0

    def on_state(self, state: UavState) -> None:
        """One decoded state (bus thread)."""
        self.on_states((state,))

    def on_states(self, states: Sequence[UavState]) -> None:
        """Decoded states received together (one lock for all; the writer gets them as one offer)."""
        now = time.time_ns()
        with self._lock:
            count, live = self.count, self.live
            for state in states:
                if count:
                    self._count(state.uav_id, state.seq)
                mission = state.mission_id
                if mission is not None and live:
                    bucket = self._live.get(mission)
                    if bucket is None:
                        bucket = self._live[mission] = {}
                    bucket[state.uav_id] = state
        if self.writer is not None:
            self.writer.offer_many(states, received_ns=now, block_s=self.block_s)

    def _count(self, uav: str, seq: int) -> None:
        self.received += 1
        last = self._last_seq.get(uav)
        if last is None or seq > last:
            if last is not None and seq > last + 1:
                self.gaps += seq - last - 1
            self._last_seq[uav] = seq
        else:
            self.out_of_order += 1
            if seq < last - 1000:  # an agent restarted: follow its new numbering
                self._last_seq[uav] = seq

    def take_live(self) -> dict[str, list[UavState]]:
        """The newest state per UAV of each mission since the last call."""
        with self._lock:
            live, self._live = self._live, {}
        return {m: list(states.values()) for m, states in live.items()}

    def counters(self) -> dict[str, int]:
        """``received``, ``gaps``, ``out_of_order`` and the UAVs tracked."""
        with self._lock:
            return {
                "received": self.received,
                "gaps": self.gaps,
                "out_of_order": self.out_of_order,
                "uavs": len(self._last_seq),
            }
