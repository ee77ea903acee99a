"""The ground station's ingest: where its UAV states come from, and how their storage is doing (DESIGN §1, §6, §9).

The station sees states only through a :class:`~server.bus.base.StateSource`; its
:class:`~server.bus.zenoh_bus.ZenohBus` takes them from its ingest (``states=``), so the fleet
inbox and the live buffer register on the bus as on any other. An :class:`IngestSource` is that
source plus what the station asks about storage: :meth:`~IngestSource.counters` (``/metrics``),
:meth:`~IngestSource.health` (``/readyz``, whether silence means anything), :meth:`~IngestSource.poll`
(restart what died), :meth:`~IngestSource.listening` (hear the fleet at once, for restart recovery)
and :meth:`~IngestSource.close`. Two kinds, chosen by :func:`open_ingest` (the worker spawned
earlier, held, by :func:`spawn_ingest`):

* :class:`RelayedIngest` (default, ``SKYRING_INGEST_PROCESS``): the storage worker process
  (:class:`~server.ingest.storage_process.StorageProcess`) subscribes, decodes, counts and stores
  every sample, and relays the newest state per UAV every 10 ms on a pipe
  (:mod:`server.ingest.relay`); the relay reader thread delivers each frame as one batch. The
  counters are the worker's. While its feed cannot be trusted (starting, restarting, unlinked)
  :attr:`IngestHealth.hearing` is False: the fleet registry then holds its links.
* :class:`LocalIngest` (ingest in this process, or a router on a port the worker cannot know):
  a Zenoh subscriber of its own (:class:`~server.bus.zenoh_bus.ZenohStates`) decodes each sample,
  counts it (:class:`~server.ingest.states.SeqCounter`), offers it to a
  :class:`~server.store.TelemetryWriter` thread, then delivers it.

Either way a sample is decoded once from JSON, and judged once for plausibility (the ingest's
:attr:`~IngestSource.gate`), by whoever stores it (docs/operations.md, docs/plausibility.md).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Protocol

import zenoh
from sqlalchemy import Engine

from protocol import Keys, MalformedCounter, UavState
from server.bus.base import Registration, StateCallback, StateCallbacks, StatesCallback, StateSource
from server.bus.credentials import BusAuth
from server.bus.zenoh_bus import ZenohStates
from server.ingest.gate_link import WorkerGate
from server.ingest.states import Gate, GatedStates, SeqCounter, StateGate, ingest_report, store, stored_seqs
from server.ingest.storage_process import StorageProcess, router_endpoint_for, telemetry_counters
from server.settings import Settings
from server.store import TelemetryWriter

__all__ = ["IngestHealth", "IngestSource", "LocalIngest", "RelayedIngest", "open_ingest", "spawn_ingest"]

log = logging.getLogger("skyring.server.ingest")

REPORT_SILENCE_S = 3.0
"""A storage worker whose last report is older than this is not storing (it reports every 0.2 s)."""


@dataclass(frozen=True)
class IngestHealth:
    """How the ingest is doing now."""

    storing: str
    """``"ok"``, or why samples are not being stored (``/readyz`` check ``writer``)."""
    hearing: bool
    """Whether states can reach the station now (else the fleet's silence is no news of it)."""
    deaf_since_mono_s: float | None
    """When not hearing: monotonic time of the last sign that the feed worked (None: now)."""
    worker_restarts: int | None
    """Restarts of the storage worker (None: samples are stored in this process)."""


class IngestSource(StateSource, Protocol):
    """The station's source of states and its telemetry storage (module docstring)."""

    @property
    def gate(self) -> Gate:
        """The plausibility gate its states have passed (only admitted states are delivered)."""
        ...

    def counters(self) -> dict[str, float]:
        """The telemetry counters of ``/metrics`` (:func:`~server.ingest.storage_process.telemetry_counters`)."""
        ...

    def health(self) -> IngestHealth:
        """How it is doing now (any thread)."""
        ...

    def poll(self) -> None:
        """Restart what died (call it periodically from one thread)."""
        ...

    def listening(self) -> AbstractContextManager[None]:
        """For the duration of the block, states reach the callbacks even while the feed is not
        trusted yet (restart recovery hears the fleet at once)."""
        ...

    def close(self) -> None:
        """Stop: nothing is delivered afterwards; what was received is stored (idempotent)."""
        ...


class LocalIngest:
    """States from a subscriber of this process, counted and stored here (module docstring).

    Owns ``writer`` (closed by :meth:`close`); bad payloads are counted in :attr:`malformed`."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        writer: TelemetryWriter,
        *,
        last_seq: Mapping[str, int] | None = None,
        gate: bool = True,
    ) -> None:
        self.writer = writer
        # implausible states are neither stored nor delivered (unless ``gate`` is off); ``last_seq``:
        # the store's newest seq per UAV (stored_seqs)
        self.gate: StateGate = StateGate(enabled=gate)
        self.counter = SeqCounter(self.gate, last_seq=last_seq)
        self.malformed = MalformedCounter()
        self._callbacks = StateCallbacks()
        self._states = ZenohStates(session, keys, self.malformed)
        self._states.on_states(self._store)

    def _store(self, states: Sequence[UavState]) -> None:
        admitted = store(states, self.counter, self.writer)  # never waits: a full queue drops (counted)
        if admitted:
            self._callbacks.deliver(admitted)  # stored before anyone else sees it

    def on_state(self, callback: StateCallback) -> Registration:
        return self._callbacks.on_state(callback)

    def on_states(self, callback: StatesCallback) -> Registration:
        return self._callbacks.on_states(callback)

    def counters(self) -> dict[str, float]:
        return telemetry_counters(ingest_report(self.counter, self.malformed, self.writer))

    def health(self) -> IngestHealth:
        return IngestHealth("ok" if self.writer.alive else "stopped", True, None, None)

    def poll(self) -> None:
        """Nothing to restart (a dead writer shows in :meth:`health`)."""

    def listening(self) -> AbstractContextManager[None]:
        return contextlib.nullcontext()  # the subscriber hears the fleet already

    def close(self) -> None:
        self._states.close()
        self.writer.close(timeout=10.0)


class RelayedIngest:
    """States relayed by the storage worker, delivered in the batches they arrive in (module docstring).

    Takes over ``storage`` (not started yet; its ``on_states`` must be unset) and its lifetime:
    :meth:`close` stops it. ``session`` (or one given later to :meth:`bind`) and ``keys`` serve
    :meth:`listening` only; bad payloads
    heard then are counted in :attr:`malformed` (the worker counts them too, for ``/metrics``)."""

    def __init__(self, storage: StorageProcess, session: zenoh.Session | None, keys: Keys) -> None:
        if storage.on_states is not None:
            raise ValueError("the storage process relays its states to another consumer already")
        self.storage = storage
        self.gate: WorkerGate = WorkerGate(storage)  # the worker relays only what it admitted
        self.malformed = MalformedCounter()
        self._session = session
        """None until :meth:`bind` (a worker spawned before the station's session opened)."""
        self._keys = keys
        self._callbacks = StateCallbacks()
        storage.on_states = self._callbacks.deliver

    def on_state(self, callback: StateCallback) -> Registration:
        return self._callbacks.on_state(callback)

    def on_states(self, callback: StatesCallback) -> Registration:
        return self._callbacks.on_states(callback)

    def counters(self) -> dict[str, float]:
        return self.storage.counters()

    def health(self) -> IngestHealth:
        st = self.storage
        age_s = st.report_age_s()
        if not st.alive:
            storing = "storage worker stopped (restarting)"
        elif not st.ready:
            storing = "storage worker starting"
        elif age_s > REPORT_SILENCE_S:
            storing = f"storage worker silent for {age_s:.1f} s"
        else:
            storing = "ok"
        feeding = st.feeding
        return IngestHealth(storing, feeding, None if feeding else st.fed_until_mono_s, st.restarts)

    def poll(self) -> None:
        self.storage.check()

    def bind(self, session: zenoh.Session) -> None:
        """The station's session, for :meth:`listening` (the worker was spawned before it opened)."""
        self._session = session

    @contextlib.contextmanager
    def listening(self) -> Iterator[None]:
        """A state subscriber of this process for the duration of the block, delivering as the
        relay does (each sample then also comes through the relay once it feeds: both consumers
        of the station keep only the newest state per UAV)."""
        if self._session is None:
            raise RuntimeError("no Zenoh session to listen with yet (bind() one)")
        with ZenohStates(self._session, self._keys, self.malformed) as direct:
            gated = GatedStates(direct, self.gate.local)  # judged here, as the worker judges what it relays
            try:
                with gated.on_states(self._callbacks.deliver):
                    yield
            finally:
                gated.close()

    def close(self) -> None:
        self.storage.stop()


def _uses_worker(settings: Settings) -> tuple[bool, str | None]:
    """Whether the settings store telemetry in the storage worker, and the embedded router's endpoint."""
    s = settings
    endpoint = router_endpoint_for(s.zenoh_listen) if s.embedded_router else None
    return s.ingest_process and (endpoint is not None or not s.embedded_router), endpoint


def spawn_ingest(settings: Settings, keys: Keys, *, bus_auth: BusAuth | None = None) -> RelayedIngest | None:
    """The first half of opening the ingest, before the store is migrated (issue 16 target 6): the
    storage worker the settings ask for, spawned *held* (:meth:`StorageProcess.start`) so that its
    imports run on the other core while the station migrates the store and opens its session;
    :func:`open_ingest` releases it. None when telemetry is stored in this process."""
    s = settings
    uses_worker, endpoint = _uses_worker(s)
    if not uses_worker:
        return None
    storage = StorageProcess(
        database_url=s.database_url,
        prefix=keys.prefix,
        connect=[endpoint] if endpoint is not None else s.zenoh_connect,
        zenoh_config=s.zenoh_config_file if not s.embedded_router else None,
        credentials=bus_auth.storage if bus_auth is not None else None,
        own_zid=bus_auth.storage_own_zid if bus_auth is not None else True,
        batch_size=s.writer_batch_size,
        max_delay_s=s.writer_max_delay_s,
        queue_size=s.writer_queue_size,
        gate=s.plausibility_gate,
    )
    relayed = RelayedIngest(storage, None, keys)
    storage.start(wait=False, hold=True)
    return relayed


def open_ingest(
    settings: Settings,
    engine: Engine,
    session: zenoh.Session,
    keys: Keys,
    *,
    bus_auth: BusAuth | None = None,
    spawned: RelayedIngest | None = None,
) -> IngestSource:
    """The ingest ``settings`` ask for, started: the storage worker (connected to the embedded
    router or to ``SKYRING_ZENOH_CONNECT``), or storage in this process when the worker is off
    or cannot find the router (a port chosen by the OS). ``spawned``: the worker
    :func:`spawn_ingest` started held (released now that the store is migrated and ``session``,
    the embedded router, listens); without it the worker is spawned here."""
    s = settings
    if spawned is None:
        spawned = spawn_ingest(s, keys, bus_auth=bus_auth)
    if spawned is not None:
        spawned.bind(session)
        spawned.storage.release()  # its imports take ~1 s: the station went on starting meanwhile
        return spawned
    if s.ingest_process:
        log.warning("the router's port is chosen by the OS: telemetry is stored in this process")
    writer = TelemetryWriter(
        engine, maxsize=s.writer_queue_size, batch_size=s.writer_batch_size, max_delay_s=s.writer_max_delay_s
    )
    return LocalIngest(session, keys, writer, last_seq=stored_seqs(engine), gate=s.plausibility_gate)
