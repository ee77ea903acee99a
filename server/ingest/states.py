"""The two things done with every decoded UAV state: loss counting by ``seq`` and the live buffer (DESIGN §1, §6).

* :class:`SeqCounter` (where states are stored: the storage worker, :mod:`server.ingest.worker`, or
  the ground station when it stores them itself, :class:`server.ingest.source.LocalIngest`)
  counts every sample (``received``) and checks its ``seq`` against the UAV's previous one: a
  jump forward by k > 1 adds k - 1 to ``gaps`` (samples the network lost before they reached the
  ground station); a ``seq`` at or below the previous one is counted as ``out_of_order`` (a
  duplicate or a restarted agent, which starts again at 0). A new ingest (a restarted ground
  station or storage worker) starts from the store's newest ``seq`` per UAV (:func:`stored_seqs`),
  so the samples sent while nobody stored them are gaps too, not silently forgotten (issue 13).
  :func:`store` counts a batch and
  offers it to the :class:`~server.store.TelemetryWriter` under the missions its samples name;
  :func:`ingest_report` is the counters of that path (the worker's report line, in-process ``/metrics``).
* :class:`LiveBuffer` (the ground station) keeps the newest state per UAV of each mission for the
  live fan-out; :meth:`LiveBuffer.take` is drained every few ms by the WebSocket hub's feeder.
* :class:`StateGate` quarantines implausible states (:mod:`protocol.plausible`: impossible motion
  for the mission's limits, a ``seq`` far back, a ``t_s`` jump; issue 15): a :class:`SeqCounter`
  given one counts and stores only the states it admits (a quarantined state is not stored, and
  moves no ``seq`` baseline: gaps and out-of-order counts stay right under a spoofed sequence); the
  ingest that stores them delivers only those to the ground station's consumers (live buffer, fleet
  registry, live metrics; :mod:`server.ingest.source`), which then never see a quarantined state:
  each state is judged once. :class:`GatedStates` puts a gate in front of another source (what the
  station hears directly while recovering). The gate counts them by kind and keeps, per UAV, those
  not yet taken by the fleet inbox (:meth:`StateGate.take_quarantined`).

Both take a batch under one lock and are registered on a state source
(:class:`server.bus.base.StateSource`), so they run on its thread (Zenoh's, the worker's drain,
the station's relay reader) and do the least they can. ``malformed`` payloads never reach here:
the subscriber counts them (:class:`protocol.MalformedCounter`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol

import msgspec
from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError

from protocol import MalformedCounter, UavState
from protocol.mission import MissionSpec
from protocol.plausible import FLEET_LIMITS, KINDS, ImplausibleKind, PlausibilityLimits, PlausibilityTracker
from protocol.plausible import limits_for as _limits_for
from server.bus.base import Registration, StateCallback, StateCallbacks, StatesCallback, StateSource
from server.store.telemetry import newest_seqs
from server.store.writer import TelemetryWriter

__all__ = [
    "Followed",
    "Gate",
    "GatedStates",
    "LiveBuffer",
    "SeqCounter",
    "StateGate",
    "followed_limits",
    "ingest_report",
    "mission_limits",
    "state_sample",
    "store",
    "stored_seqs",
]

log = logging.getLogger(__name__)

_RESTART_BACK = 1000
"""A ``seq`` this far below the previous one is an agent that restarted: its new numbering is followed."""


def state_sample(state: UavState) -> dict[str, Any]:
    """A UAV state as the JSON-ready sample of the API and the WebSocket ``state`` frames."""
    return msgspec.structs.asdict(state)


def mission_limits(spec: MissionSpec, time_scale: float | None = None) -> PlausibilityLimits:
    """The plausibility limits of a mission: its largest airspeed plus its wind, its turn-rate limit."""
    return _limits_for(
        airspeed_max_mps=spec.airspeed_max_mps,
        turn_rate_max_radps=spec.turn_rate_max_radps,
        wind_mps=spec.wind_mps,
        time_scale=time_scale,
    )


Followed = dict[str, tuple[MissionSpec, float, PlausibilityLimits]]
"""Mission id -> (spec, time scale, its limits): what a gate judges each mission's states with."""


def followed_limits(known: Followed, missions: Iterable[tuple[str, MissionSpec, float]]) -> tuple[Followed, bool]:
    """The limits of ``missions`` ``(id, spec, time_scale)``, reusing those of ``known`` whose spec (the
    same object) and time scale are unchanged, and whether they differ from ``known``."""
    now: Followed = {}
    for mid, spec, scale in missions:
        had = known.get(mid)
        now[mid] = (
            had
            if had is not None and had[0] is spec and had[1] == scale
            else (spec, scale, mission_limits(spec, scale))
        )
    return now, now.keys() != known.keys() or any(now[k] is not known[k] for k in now)


class Gate(Protocol):
    """What the station asks of its plausibility gate: :class:`StateGate` (it judges here) or
    :class:`server.ingest.gate_link.WorkerGate` (its storage worker judges)."""

    def admit(self, states: Sequence[UavState]) -> Sequence[UavState]: ...
    def follow(self, missions: Iterable[tuple[str, MissionSpec, float]]) -> None: ...
    def take_quarantined(self) -> dict[str, tuple[int, ImplausibleKind]]: ...
    def counts(self) -> dict[str, int]: ...


class StateGate:
    """Quarantine of implausible states (module docstring; :mod:`protocol.plausible`); thread-safe.

    A state of a mission set with :meth:`set_limits` is judged with that mission's limits, any other
    with :data:`~protocol.plausible.FLEET_LIMITS`. ``clock``: the receipt clock (monotonic s).
    ``enabled=False``: every state is admitted unjudged (``SKYRING_PLAUSIBILITY_GATE=false``, to
    measure the gate's cost; nothing is ever quarantined)."""

    def __init__(self, *, clock: Callable[[], float] = time.monotonic, enabled: bool = True) -> None:
        self.enabled = enabled
        self._lock = threading.Lock()
        self._clock = clock
        self._tracker = PlausibilityTracker()
        self._limits: dict[str | None, PlausibilityLimits] = {}
        self._pending: dict[str, tuple[int, ImplausibleKind]] = {}
        self._followed: Followed = {}

    def set_limits(self, by_mission: Mapping[str, PlausibilityLimits]) -> None:
        """The limits of each mission by id (replacing the previous ones)."""
        with self._lock:
            self._limits = {k: v for k, v in by_mission.items()}  # keys widened to str | None

    def follow(self, missions: Iterable[tuple[str, MissionSpec, float]]) -> None:
        """Judge the states of these missions ``(id, spec, time_scale)`` with :func:`mission_limits`
        (every other state with the fleet's); limits are rebuilt only for a new spec or time scale."""
        self._followed, changed = followed_limits(self._followed, missions)
        if changed:
            self.set_limits({k: v[2] for k, v in self._followed.items()})

    def admit(self, states: Sequence[UavState]) -> Sequence[UavState]:
        """The plausible ones of ``states`` received together, in order (``states`` itself when all are)."""
        if not self.enabled or not states:
            return states
        now = self._clock()
        with self._lock:
            rejected = self._tracker.check_many(states, now, self._limits, FLEET_LIMITS)
            if not rejected:
                return states
            pending = self._pending
            for i, kind in rejected:
                uav = states[i].uav_id
                before = pending.get(uav)
                pending[uav] = ((before[0] if before is not None else 0) + 1, kind)
        out = list(states)
        for i, _ in reversed(rejected):
            del out[i]
        return out

    def take_quarantined(self) -> dict[str, tuple[int, ImplausibleKind]]:
        """Per UAV, the states quarantined since the last call and the kind of the last one."""
        with self._lock:
            pending, self._pending = self._pending, {}
        return pending

    def counts(self) -> dict[str, int]:
        """Quarantined states by kind (every kind of :data:`~protocol.plausible.KINDS`), and ``restarts`` followed."""
        with self._lock:
            q = self._tracker.quarantined
            return {**{k: q[k] for k in KINDS}, "restarts": self._tracker.restarts}


class GatedStates:
    """A :class:`~server.bus.base.StateSource` that delivers what ``gate`` admits of ``source``'s batches.

    Registers on ``source`` once (each state is judged once, whatever the consumers); :meth:`close`
    unregisters."""

    def __init__(self, source: StateSource, gate: StateGate) -> None:
        self.gate = gate
        self._callbacks = StateCallbacks()
        self._reg = source.on_states(self._deliver)

    def _deliver(self, states: Sequence[UavState]) -> None:
        admitted = self.gate.admit(states)
        if admitted:
            self._callbacks.deliver(admitted)

    def on_state(self, callback: StateCallback) -> Registration:
        return self._callbacks.on_state(callback)

    def on_states(self, callback: StatesCallback) -> Registration:
        return self._callbacks.on_states(callback)

    def close(self) -> None:
        """Stop taking states from the source (idempotent)."""
        self._reg.cancel()


class SeqCounter:
    """Samples received, seq gaps and out-of-order samples, per UAV (module docstring); thread-safe.

    ``gate``: count only what it admits (:meth:`on_states` returns that); without one, every state.
    ``last_seq``: the previous ``seq`` per UAV to count from (:func:`stored_seqs` at a restart); the
    UAVs it names are not counted in ``uavs`` until heard."""

    def __init__(self, gate: StateGate | None = None, *, last_seq: Mapping[str, int] | None = None) -> None:
        self.gate = gate
        self._lock = threading.Lock()
        self._last_seq: dict[str, int] = dict(last_seq) if last_seq is not None else {}
        self._heard: set[str] = set()
        self.received = 0
        self.gaps = 0
        self.out_of_order = 0

    def on_state(self, state: UavState) -> None:
        """Count one decoded state."""
        self.on_states((state,))

    def on_states(self, states: Sequence[UavState]) -> Sequence[UavState]:
        """Count decoded states received together, in arrival order (one lock for all); those admitted."""
        received = len(states)
        if self.gate is not None:
            states = self.gate.admit(states)
        with self._lock:
            last_seq = self._last_seq
            self.received += received
            heard = self._heard
            for state in states:
                uav, seq = state.uav_id, state.seq
                heard.add(uav)
                last = last_seq.get(uav)
                if last is None or seq > last:
                    if last is not None and seq > last + 1:
                        self.gaps += seq - last - 1
                    last_seq[uav] = seq
                else:
                    self.out_of_order += 1
                    if seq < last - _RESTART_BACK:
                        last_seq[uav] = seq
        return states

    def counters(self) -> dict[str, int]:
        """``received``, ``gaps``, ``out_of_order`` and the UAVs tracked."""
        with self._lock:
            return {
                "received": self.received,
                "gaps": self.gaps,
                "out_of_order": self.out_of_order,
                "uavs": len(self._heard),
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


def stored_seqs(engine: Engine) -> dict[str, int]:
    """The newest stored ``seq`` per UAV (:func:`server.store.telemetry.newest_seqs`), to seed a new
    :class:`SeqCounter` with; ``{}`` (logged) when the store cannot answer: the ingest then starts
    without a baseline, as before, rather than not at all."""
    try:
        with engine.connect() as conn:
            return newest_seqs(conn)
    except SQLAlchemyError as e:
        log.warning("no seq baseline from the store (%s): samples lost before this start are not counted", e)
        return {}


def store(
    states: Sequence[UavState], counter: SeqCounter, writer: TelemetryWriter, *, block_s: float = 0.0
) -> Sequence[UavState]:
    """Count decoded states received together and offer them to ``writer`` as one batch; those
    the counter's gate admitted (all, without a gate).

    ``block_s``: how long to wait for room in the writer's queue (0, the default and what the
    storage worker does: never; a full queue drops, counted there). A wait holds the caller's
    thread, and with it Zenoh's delivery when that thread drains a subscriber: back-pressure on
    every BLOCK publisher behind the same router (issue 13)."""
    now = time.time_ns()
    admitted = counter.on_states(states)  # a quarantined state is not stored
    if admitted:
        writer.offer_many(admitted, received_ns=now, block_s=block_s)
    return admitted


def ingest_report(counter: SeqCounter, malformed: MalformedCounter, writer: TelemetryWriter) -> dict[str, Any]:
    """The counters of one ingest: the writer's :meth:`~server.store.TelemetryWriter.stats`, and
    ``received`` (malformed included), ``decoded``, ``malformed``, ``gaps``, ``out_of_order``, ``uavs``
    and, when ``counter`` has a gate, ``quarantined_{kind}`` (:data:`~protocol.plausible.KINDS`) and
    ``plausible_restarts``."""
    c = counter.counters()
    bad = malformed.total
    gate = counter.gate
    quarantined: dict[str, int] = {}
    if gate is not None:
        counts = gate.counts()
        quarantined = {f"quarantined_{k}": counts[k] for k in KINDS}
        quarantined["plausible_restarts"] = counts["restarts"]
    return {
        **quarantined,
        **writer.stats(),
        "received": c["received"] + bad,
        "decoded": c["received"],
        "malformed": bad,
        "gaps": c["gaps"],
        "out_of_order": c["out_of_order"],
        "uavs": c["uavs"],
    }
