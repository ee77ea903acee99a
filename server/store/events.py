"""Repository functions of the event log (``events``): mission events and the audit trail.

Conventions: :mod:`server.store.repo` (an ``Executor`` in, no commit, frozen records out).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Mapping, Sequence
from typing import Any, Final, cast

from sqlalchemy import Table, insert, select

from protocol.keys import validate_id
from protocol.messages import check_json_finite
from server.store.models import Event
from server.store.records import EventRecord
from server.store.sql import Executor, check_page, check_stamp_ns, eq_or_null
from server.store.types import utc_now

__all__ = ["append_event", "append_events", "list_events", "list_events_of_type"]

_EVENT_TYPE_RE: Final = re.compile(r"\A[a-z][a-z0-9_.-]{0,63}\Z")
_events = cast(Table, Event.__table__)


def append_event(
    conn: Executor,
    type: str,
    *,
    mission_id: str | None = None,
    detail: Mapping[str, Any] | None = None,
    actor: str | None = None,
    result: str | None = None,
    t_s: float | None = None,
    stamp_ns: int | None = None,
) -> EventRecord:
    """Append an event and return it with its id.

    ``type``: ``^[a-z][a-z0-9_.-]{0,63}$`` (as on the wire); ``detail``: a JSON object
    (finite numbers only); ``actor``: who caused it; ``result``: the outcome; ``t_s``:
    mission time (s); ``stamp_ns``: when it happened (UNIX ns, default now).
    """
    values = _event_values(type, mission_id, detail, actor, result, t_s, stamp_ns)
    new_id = conn.execute(_INSERT_EVENT, values).scalar_one()
    return EventRecord(id=new_id, **values)


def append_events(conn: Executor, events: Sequence[Mapping[str, Any]]) -> list[EventRecord]:
    """Append many events (each a mapping of :func:`append_event`'s arguments) with ONE
    executemany; returns them with their ids, in the given order. Every event is checked
    before any is written: one bad event raises ``ValueError`` and nothing is stored."""
    for ev in events:
        if unknown := set(ev) - _EVENT_ARGS:
            raise ValueError(f"unknown event argument(s): {', '.join(sorted(unknown))}")
    rows = [
        _event_values(
            ev["type"], ev.get("mission_id"), ev.get("detail"), ev.get("actor"), ev.get("result"),
            ev.get("t_s"), ev.get("stamp_ns"),
        )
        for ev in events
    ]  # fmt: skip
    if not rows:
        return []
    ids = conn.execute(_INSERT_EVENTS, rows).scalars().all()
    return [EventRecord(id=i, **values) for i, values in zip(ids, rows, strict=True)]


def _event_values(
    type: str,
    mission_id: str | None,
    detail: Mapping[str, Any] | None,
    actor: str | None,
    result: str | None,
    t_s: float | None,
    stamp_ns: int | None,
) -> dict[str, Any]:
    """An events row, validated (:func:`append_event`)."""
    if not isinstance(type, str) or not _EVENT_TYPE_RE.match(type):
        raise ValueError(f"event type {type!r} must match ^[a-z][a-z0-9_.-]{{0,63}}$")
    if mission_id is not None:
        validate_id(mission_id, what="mission id")
    if t_s is not None and not math.isfinite(t_s):
        raise ValueError(f"t_s must be finite, got {t_s}")
    check_json_finite(detail or {}, "detail")
    return {
        "mission_id": mission_id,
        "type": type,
        "detail": dict(detail or {}),
        "actor": actor,
        "result": result,
        "t_s": t_s,
        "stamp_ns": check_stamp_ns(time.time_ns() if stamp_ns is None else stamp_ns, "stamp_ns"),
        "created_at": utc_now(),
    }


_INSERT_EVENT: Final = insert(_events).returning(_events.c.id)
"""One statement for every event (values as parameters): compiled once, not once per event."""
_EVENT_ARGS: Final = frozenset({"type", "mission_id", "detail", "actor", "result", "t_s", "stamp_ns"})
_INSERT_EVENTS: Final = insert(_events).returning(_events.c.id, sort_by_parameter_order=True)
"""Many events in one executemany ("insertmanyvalues"); the ids come back in parameter order."""


def list_events(
    conn: Executor,
    mission_id: str | None,
    *,
    limit: int = 100,
    offset: int = 0,
    type_prefix: str | None = None,
    after_id: int | None = None,
    since_s: float | None = None,
    until_s: float | None = None,
) -> list[EventRecord]:
    """A mission's events (``None``: events of no mission) in (stamp_ns, id) order: the time
    they happened, ties in the order they were stored; only types starting with ``type_prefix``
    when given, only those stored after the event ``after_id`` (ids grow as events are stored),
    only those whose mission time ``t_s`` is in [since_s, until_s] (events without one are left
    out when a bound is given) — all filtered before the page is cut."""
    stmt = select(*_events.c).where(eq_or_null(_events.c.mission_id, mission_id))
    if type_prefix:
        stmt = stmt.where(_events.c.type.startswith(type_prefix, autoescape=True))
    if after_id is not None:
        stmt = stmt.where(_events.c.id > after_id)
    if since_s is not None:
        stmt = stmt.where(_events.c.t_s >= since_s)
    if until_s is not None:
        stmt = stmt.where(_events.c.t_s <= until_s)
    return _events_page(conn, stmt, limit, offset)


def list_events_of_type(conn: Executor, type_prefix: str, *, limit: int = 100, offset: int = 0) -> list[EventRecord]:
    """Events of every mission and of none whose type starts with ``type_prefix`` (e.g. the audit
    trail, ``audit.``), in (stamp_ns, id) order."""
    stmt = select(*_events.c).where(_events.c.type.startswith(type_prefix, autoescape=True))
    return _events_page(conn, stmt, limit, offset)


def _events_page(conn: Executor, stmt: Any, limit: int, offset: int) -> list[EventRecord]:
    """One page of the events ``stmt`` selects, in (stamp_ns, id) order."""
    check_page(limit, offset)
    stmt = stmt.order_by(_events.c.stamp_ns, _events.c.id).limit(limit).offset(offset)
    return [EventRecord(**r._asdict()) for r in conn.execute(stmt)]
