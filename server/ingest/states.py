"""The two things done with every decoded UAV state: loss counting by ``seq`` and the live buffer (DESIGN §1, §6).

* :class:`SeqCounter` (where states are stored: the storage worker, :mod:`server.ingest.worker`, or
  the ground station when it stores them itself, :class:`server.ingest.source.LocalIngest`)
  counts every sample (``received``) and checks its ``seq`` against the UAV's previous one: a
  jump forward by k > 1 adds k - 1 to ``gaps`` (samples the network lost before they reached the
  ground station); a ``seq`` at or below the previous one is counted as ``out_of_order`` (a
  duplicate or a restarted agent, which starts again at 0). :func:`store` counts a batch and
  offers it to the :class:`~server.store.TelemetryWriter` under the missions its samples name;
  :func:`ingest_report` is the counters of that path (the worker's report line, in-process ``/metrics``).
* :class:`LiveBuffer` (the ground station) keeps the newest state per UAV of each mission for the
  live fan-out; :meth:`LiveBuffer.take` is drained every few ms by the WebSocket hub's feeder.

Both take a batch under one lock and are registered on a state source
(:class:`server.bus.base.StateSource`), so they run on its thread (Zenoh's, the worker's drain,
the station's relay reader) and do the least they can. ``malformed`` payloads never reach here:
the subscriber counts them (:class:`protocol.MalformedCounter`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

import msgspec

from protocol import MalformedCounter, UavState
from server.store import TelemetryWriter

__all__ = ["LiveBuffer", "SeqCounter", "ingest_report", "state_sample", "store"]

_RESTART_BACK = 1000
"""A ``seq`` this far below the previous one is an agent that restarted: its new numbering is followed."""


def state_sample(state: UavState) -> dict[str, Any]:
    """A UAV state as the JSON-ready sample of the API and the WebSocket ``state`` frames."""
    return msgspec.structs.asdict(state)


class SeqCounter:
    """Samples received, seq gaps and out-of-order samples, per UAV (module docstring); thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._last_seq: dict[str, int] = {}
        self.received = 0
        self.gaps = 0
        self.out_of_order = 0

    def on_state(self, state: UavState) -> None:
        """Count one decoded state."""
        self.on_states((state,))

    def on_states(self, states: Sequence[UavState]) -> None:
        """Count decoded states received together, in arrival order (one lock for all)."""
        with self._lock:
            last_seq = self._last_seq
            self.received += len(states)
            for state in states:
                uav, seq = state.uav_id, state.seq
                last = last_seq.get(uav)
                if last is None or seq > last:
                    if last is not None and seq > last + 1:
                        self.gaps += seq - last - 1
                    last_seq[uav] = seq
                else:
                    self.out_of_order += 1
                    if seq < last - _RESTART_BACK:
                        last_seq[uav] = seq

    def counters(self) -> dict[str, int]:
        """``received``, ``gaps``, ``out_of_order`` and the UAVs tracked."""
        with self._lock:
            return {
                "received": self.received,
                "gaps": self.gaps,
                "out_of_order": self.out_of_order,
                "uavs": len(self._last_seq),
            }


class LiveBuffer:
    """The newest state per UAV of each mission since the last :meth:`take` (module docstring); thread-safe.

    States without a mission are not kept (nobody watches them live)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._live: dict[str, dict[str, UavState]] = {}

    def on_state(self, state: UavState) -> None:
        """Keep one decoded state."""
        self.on_states((state,))

    def on_states(self, states: Sequence[UavState]) -> None:
        """Keep decoded states received together (the later of two of one UAV wins)."""
        with self._lock:
            live = self._live
            for state in states:
                mission = state.mission_id
                if mission is not None:
                    bucket = live.get(mission)
                    if bucket is None:
                        bucket = live[mission] = {}
                    bucket[state.uav_id] = state

    def take(self) -> dict[str, list[UavState]]:
        """The newest state per UAV of each mission since the last call, by mission id."""
        with self._lock:
            live, self._live = self._live, {}
        return {m: list(states.values()) for m, states in live.items()}


def store(states: Sequence[UavState], counter: SeqCounter, writer: TelemetryWriter, *, block_s: float = 0.0) -> None:
    """Count decoded states received together and offer them to ``writer`` as one batch.

    ``block_s``: how long to wait for room in the writer's queue (0: never, a full queue drops,
    counted there; the storage worker waits instead: back-pressure, not loss)."""
    now = time.time_ns()
    counter.on_states(states)
    writer.offer_many(states, received_ns=now, block_s=block_s)


def ingest_report(counter: SeqCounter, malformed: MalformedCounter, writer: TelemetryWriter) -> dict[str, Any]:
    """The counters of one ingest: the writer's :meth:`~server.store.TelemetryWriter.stats`, and
    ``received`` (malformed included), ``decoded``, ``malformed``, ``gaps``, ``out_of_order``, ``uavs``."""
    c = counter.counters()
    bad = malformed.total
    return {
        **writer.stats(),
        "received": c["received"] + bad,
        "decoded": c["received"],
        "malformed": bad,
        "gaps": c["gaps"],
        "out_of_order": c["out_of_order"],
        "uavs": c["uavs"],
    }
