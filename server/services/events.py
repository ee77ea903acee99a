"""Events: their storage, their JSON, their fan-out (DESIGN §5 events, §6 ``events`` table).

Every event of the ground station — the formation manager's (``mission.started``,
``uav.lost``, ...), the live monitors' alerts (emitted through the manager) and the API's audits
(:mod:`server.api.audit`) — goes through one :class:`EventLog`: it is stored in ``events``, then
sent to its mission's WebSocket subscribers (the hub's ``publish_events``) and, for lifecycle and
fleet news (:func:`for_station`), to the station channel's. The manager's events
are queued as they are emitted (:meth:`EventLog.queue`, the manager's ``on_event``) and stored
together, ONE transaction per job or tick (:meth:`EventLog.flush`: a fleet of 2000 UAVs found at
start is 2000 events); an audit is stored at once (:meth:`EventLog.record`).

Two JSON shapes, each one pydantic model, used by every route and by the hub:

* :class:`EventOut` — a stored event: the :class:`server.store.EventRecord` row as the API
  (``GET /missions/{id}/events``, ``GET /audit``) and the WebSocket ``event`` frames show it,
  ``created_at`` as ISO 8601 (``datetime.isoformat``). Built from the record's attributes, so the
  two cannot drift (a test pins that they have the same fields).
* :class:`EmittedEventOut` — an event just emitted by an operation, before it is stored (no id,
  actor or store time): the ``events`` of an operation's answer (``POST /missions/{id}/start`` ...).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, field_validator
from sqlalchemy import Engine

from protocol import GcsEvent
from server.store import EventRecord, repo, writes

__all__ = [
    "ACTOR",
    "MAX_PENDING_EVENTS",
    "STATION_TYPES",
    "EmittedEventOut",
    "EventFilter",
    "EventLog",
    "EventOut",
    "Publish",
    "PublishStation",
    "for_station",
]

log = logging.getLogger("skyring.server.events")

ACTOR = "ground-station"
"""The actor of the events the ground station itself causes."""
MAX_PENDING_EVENTS = 100_000
"""Manager events kept queued while the store refuses them; beyond it the oldest are dropped."""

Publish = Callable[[str, list[dict[str, Any]]], None]
"""Sends a mission's stored events (their :class:`EventOut` JSON) to its subscribers (``Hub.publish_events``)."""
PublishStation = Callable[[list[dict[str, Any]]], None]
"""Sends station-channel events (:func:`for_station`) to its subscribers (``Hub.publish_station_events``)."""
STATION_TYPES = ("mission.", "uav.")
"""Event type prefixes of the station channel (:func:`for_station`)."""


def for_station(event: EventOut) -> bool:
    """Whether an event goes on the WebSocket station channel: every mission's lifecycle
    (``mission.*``) and the ``uav.*`` events of UAVs in no mission (the fleet view's news)."""
    if event.type.startswith("mission."):
        return True
    return event.type.startswith("uav.") and event.mission_id is None


class EventOut(BaseModel):
    """A stored event as the API and the WebSocket show it (module docstring)."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    mission_id: str | None
    type: str
    detail: dict[str, Any]
    actor: str | None
    result: str | None
    t_s: float | None
    stamp_ns: int
    created_at: str

    @field_validator("created_at", mode="before")
    @classmethod
    def _iso(cls, value: Any) -> Any:
        return value.isoformat() if isinstance(value, datetime) else value

    @classmethod
    def of(cls, record: EventRecord) -> EventOut:
        """The JSON of a stored event."""
        return cls.model_validate(record)


class EmittedEventOut(BaseModel):
    """An event an operation emitted (a :class:`protocol.GcsEvent` without its envelope): type,
    mission, detail, mission time ``t_s`` (s) and ``stamp_ns`` (UNIX ns)."""

    model_config = ConfigDict(from_attributes=True)

    type: str
    mission_id: str | None
    detail: dict[str, Any]
    t_s: float
    stamp_ns: int

    @classmethod
    def of(cls, event: GcsEvent) -> EmittedEventOut:
        return cls.model_validate(event)


def _row(ev: GcsEvent) -> dict[str, Any]:
    """A manager event as :func:`server.store.repo.append_events` stores it."""
    return {"type": ev.type, "mission_id": ev.mission_id, "detail": ev.detail, "t_s": ev.t_s, "stamp_ns": ev.stamp_ns}


@dataclass(frozen=True)
class EventFilter:
    """Which events of a mission to read: types starting with ``type_prefix``, stored after event
    ``after_id`` (ids grow as events are stored: a client that missed some fills the gap), mission
    time ``t_s`` in [since_s, until_s] (s)."""

    type_prefix: str | None = None
    after_id: int | None = None
    since_s: float | None = None
    until_s: float | None = None


class EventLog:
    """Stores events and fans them out (module docstring).

    ``engine``: the store. ``publish``: the hub's ``publish_events`` (None: stored only);
    ``publish_station``: the hub's ``publish_station_events`` (:func:`for_station` chooses).
    :meth:`queue` and :meth:`take` are called from the manager thread, :meth:`store_taken` from the
    store writer (:mod:`server.services.store_writer`); :meth:`record` and the reads from any thread.
    """

    def __init__(
        self,
        engine: Engine,
        *,
        publish: Publish | None = None,
        publish_station: PublishStation | None = None,
        max_pending: int = MAX_PENDING_EVENTS,
    ) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.engine = engine
        self._publish = publish
        self._publish_station = publish_station
        self._max_pending = max_pending
        self._lock = threading.Lock()
        self._pending: list[GcsEvent] = []
        self.dropped = 0
        """Manager events dropped because the store refused them for too long."""

    @property
    def pending(self) -> int:
        """Manager events queued, not stored yet."""
        return len(self._pending)

    def queue(self, ev: GcsEvent) -> None:
        """Queue a manager event; stored by the next :meth:`flush` (bounded: the oldest are dropped)."""
        with self._lock:
            if len(self._pending) >= self._max_pending:
                self._pending.pop(0)
                self.dropped += 1
            self._pending.append(ev)

    def flush(self) -> list[EventOut]:
        """Store the queued manager events in ONE transaction, then fan them out; the stored events.

        If the store fails they stay queued (bounded) for the next flush, and this returns []."""
        return self.store_taken(self.take())

    def take(self) -> list[GcsEvent]:
        """The queued manager events, no longer queued (hand them to :meth:`store_taken`)."""
        with self._lock:
            batch, self._pending = self._pending, []
        return batch

    def store_taken(self, batch: list[GcsEvent]) -> list[EventOut]:
        """Store events :meth:`take` returned, in ONE transaction, then fan them out (any thread: the
        station's store writer); the stored events. If the store fails they go back to the front of the
        queue (bounded: the oldest are dropped), for the next flush, and this returns []."""
        if not batch:
            return []
        try:
            return self._store([_row(ev) for ev in batch])
        except Exception:
            log.exception("%d events not stored yet (retried at the next tick)", len(batch))
            with self._lock:
                merged = batch + self._pending
                over = len(merged) - self._max_pending
                if over > 0:
                    del merged[:over]
                    self.dropped += over
                self._pending = merged
            return []

    def record(
        self,
        type: str,
        *,
        mission_id: str | None,
        detail: dict[str, Any],
        actor: str = ACTOR,
        result: str | None = None,
        t_s: float | None = None,
        stamp_ns: int | None = None,
    ) -> EventOut | None:
        """Store one event and fan it out; the stored event (None, logged, if the store refused it)."""
        event = {"type": type, "mission_id": mission_id, "detail": detail, "actor": actor, "result": result,
                 "t_s": t_s, "stamp_ns": stamp_ns}  # fmt: skip
        try:
            return self._store([event])[0]
        except Exception:
            log.exception("event %s of mission %s not stored", type, mission_id)
            return None

    def _store(self, events: Sequence[dict[str, Any]]) -> list[EventOut]:
        """Store events (``repo.append_event`` arguments; the actor defaults to :data:`ACTOR`) in ONE
        transaction, then send each mission's to its subscribers."""
        with writes(self.engine).begin() as conn:
            records = repo.append_events(conn, [{"actor": ACTOR, **ev} for ev in events])
        stored = [EventOut.of(r) for r in records]
        if self._publish is not None:
            by_mission: dict[str, list[dict[str, Any]]] = {}
            for out in stored:
                if out.mission_id is not None:
                    by_mission.setdefault(out.mission_id, []).append(out.model_dump())
            for mission_id, items in by_mission.items():
                self._publish(mission_id, items)
        if self._publish_station is not None:
            station = [out.model_dump() for out in stored if for_station(out)]
            if station:
                self._publish_station(station)
        return stored

    # -- reads ------------------------------------------------------------------------------
    def of_mission(
        self,
        mission_id: str | None,
        *,
        limit: int,
        offset: int,
        type_prefix: str | None = None,
        where: EventFilter | None = None,
    ) -> list[EventOut]:
        """A page of a mission's events (None: of no mission), oldest first; ``where`` narrows it
        further (:class:`EventFilter`; ``repo.list_events``)."""
        w = where or EventFilter()
        with self.engine.connect() as conn:
            records = repo.list_events(
                conn, mission_id, limit=limit, offset=offset, type_prefix=type_prefix or w.type_prefix,
                after_id=w.after_id, since_s=w.since_s, until_s=w.until_s,
            )  # fmt: skip
        return [EventOut.of(r) for r in records]

    def of_type(self, type_prefix: str, *, limit: int, offset: int) -> list[EventOut]:
        """A page of the events of every mission and of none whose type starts so, oldest first."""
        with self.engine.connect() as conn:
            records = repo.list_events_of_type(conn, type_prefix, limit=limit, offset=offset)
        return [EventOut.of(r) for r in records]
