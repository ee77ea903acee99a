"""Repository functions: the only SQL the rest of the ground station needs.

Every function takes an open :class:`~sqlalchemy.orm.Session` or
:class:`~sqlalchemy.engine.Connection` (``Executor``) and runs Core statements on it, so both
work the same. None of them commits: the caller owns the transaction
(``with engine.begin() as conn: ...`` or ``with sessions.begin() as session: ...``), so several
calls can be one atomic unit. Results are frozen records (:mod:`server.store.records`), never
live ORM rows. Exceptions: :mod:`server.store.errors`; bad arguments raise ValueError.

After an exception raised by the database (e.g. :class:`~server.store.errors.MissionExists`
from a duplicate key), PostgreSQL has aborted the transaction: roll it back before reusing the
connection (leaving a ``begin()`` block by the exception does that).

The telemetry functions live in :mod:`server.store.telemetry` and are re-exported here, so
``repo`` stays the one place to look for them.
"""

from __future__ import annotations

import math
import re
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime
from typing import Any, Final, NoReturn, cast

from sqlalchemy import (
    Table,
    delete,
    func,
    insert,
    select,
    update,
)
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from protocol.keys import validate_id
from server.store.errors import AlreadyExists, LastAdmin, MissionExists, MissionNotFound, VersionConflict
from server.store.models import (
    API_ROLES,
    MISSION_STATES,
    ApiRole,
    ApiToken,
    Event,
    Mission,
    MissionState,
    MissionUav,
    Uav,
)
from server.store.records import (
    EventRecord,
    MissionRecord,
    MissionUavRecord,
    NewToken,
    TokenRecord,
    UavRecord,
    UavSeen,
)
from server.store.sql import Executor, eq_or_null
from server.store.telemetry import (
    SQLITE_ROWS_PER_INSERT,
    TELEMETRY_COLUMNS,
    insert_telemetry,
    insert_telemetry_values,
    iter_telemetry,
    seq_coverage,
    telemetry_count_by_uav,
    telemetry_row,
    telemetry_rows,
    telemetry_values,
)
from server.store.tokens import (
    STATIC_ID_PREFIX,
    format_token,
    generate_token,
    hash_secret,
    new_static_id,
    parse_token,
    static_token_problem,
    verify_secret,
)
from server.store.types import utc_now
from sim_core.mission import MissionSpec

__all__ = [
    "DEFAULT_TARGET_ID",
    "MAX_PAGE",
    "SQLITE_ROWS_PER_INSERT",
    "TELEMETRY_COLUMNS",
    "Executor",
    "append_event",
    "append_events",
    "count_active_admins",
    "create_mission",
    "create_static_token",
    "create_token",
    "delete_mission",
    "find_static_token",
    "get_mission",
    "get_token",
    "get_uav",
    "insert_telemetry",
    "insert_telemetry_values",
    "iter_telemetry",
    "list_events",
    "list_events_of_type",
    "list_mission_uavs",
    "list_missions",
    "list_tokens",
    "list_uavs",
    "lookup_token",
    "new_mission_id",
    "replace_mission_uavs",
    "revoke_token",
    "seq_coverage",
    "telemetry_count_by_uav",
    "telemetry_row",
    "telemetry_rows",
    "telemetry_values",
    "touch_token",
    "update_mission_state",
    "upsert_uavs",
    "verify_token",
]

DEFAULT_TARGET_ID: Final = "target-1"
"""Target id of a mission created without one (the id ``skyring swarm`` gives its target)."""
MAX_PAGE: Final = 10_000
"""Largest ``limit`` a listing accepts."""
_I64_MAX: Final = 2**63 - 1
_EVENT_TYPE_RE: Final = re.compile(r"\A[a-z][a-z0-9_.-]{0,63}\Z")

_missions = cast(Table, Mission.__table__)
_mission_uavs = cast(Table, MissionUav.__table__)
_uavs = cast(Table, Uav.__table__)
_events = cast(Table, Event.__table__)
_tokens = cast(Table, ApiToken.__table__)

_TOKEN_COLUMNS: Final = tuple(_tokens.c[n] for n in ("id", "name", "role", "created_at", "revoked_at", "last_used_at"))
_MISSION_UAV_COLUMNS: Final = tuple(c for c in _mission_uavs.columns if c.name != "mission_id")


def _dialect_name(conn: Executor) -> str:
    return conn.get_bind().dialect.name if isinstance(conn, Session) else conn.dialect.name


def _check_page(limit: int, offset: int) -> None:
    if not 1 <= limit <= MAX_PAGE:
        raise ValueError(f"limit must be in 1..{MAX_PAGE}, got {limit}")
    if offset < 0:
        raise ValueError(f"offset must be >= 0, got {offset}")


def _check_time_scale(time_scale: float) -> float:
    if not (math.isfinite(time_scale) and 0 < time_scale <= 1000):
        raise ValueError(f"time_scale must be in (0, 1000], got {time_scale}")
    return time_scale


def _check_json_finite(value: Any, where: str, depth: int = 0) -> None:
    """Refuse NaN and infinity anywhere in a JSON value (JSON has neither), and deep nesting."""
    if depth > 32:
        raise ValueError(f"{where} is nested deeper than 32 levels")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where} is {value!r}: JSON numbers must be finite")
    if isinstance(value, Mapping):
        for k, item in value.items():
            _check_json_finite(item, f"{where}.{k}", depth + 1)
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_json_finite(item, f"{where}[{i}]", depth + 1)


def _check_stamp_ns(value: int, what: str) -> int:
    if not 0 <= value <= _I64_MAX:
        raise ValueError(f"{what} must be in 0..2^63-1 (UNIX ns), got {value}")
    return value


# --- missions ---------------------------------------------------------------------------


def new_mission_id() -> str:
    """A fresh mission id following the id rule: ``m-`` and 12 hex digits."""
    return f"m-{uuid.uuid4().hex[:12]}"


def _mission(row: Any) -> MissionRecord:
    return MissionRecord(**row._asdict())


def create_mission(
    conn: Executor,
    spec: MissionSpec,
    *,
    mission_id: str | None = None,
    target_id: str = DEFAULT_TARGET_ID,
    time_scale: float = 1.0,
) -> MissionRecord:
    """Store a new mission in state ``draft`` at version 1 and return it.

    ``mission_id`` defaults to :func:`new_mission_id`; ``time_scale`` is mission seconds per
    wall second, in (0, 1000]. Raises MissionExists if the id is taken, ValueError for an id
    that breaks the id rule.
    """
    mid = new_mission_id() if mission_id is None else validate_id(mission_id, what="mission id")
    validate_id(target_id, what="target id")
    now = utc_now()
    record = MissionRecord(
        id=mid,
        name=spec.name,
        state="draft",
        spec=spec.model_dump(mode="json"),
        architecture=spec.architecture,
        ordering=spec.ordering,
        t0_ns=None,
        time_scale=_check_time_scale(time_scale),
        target_id=target_id,
        created_at=now,
        updated_at=now,
        version=1,
    )
    try:
        conn.execute(insert(_missions).values(**_record_values(record)))
    except IntegrityError as e:
        raise MissionExists(mid) from e
    return record


def _record_values(record: MissionRecord) -> dict[str, Any]:
    return {name: getattr(record, name) for name in MissionRecord.__dataclass_fields__}


def get_mission(conn: Executor, mission_id: str) -> MissionRecord | None:
    """The mission with this id, or None."""
    row = conn.execute(select(*_missions.c).where(_missions.c.id == mission_id)).one_or_none()
    return None if row is None else _mission(row)


def list_missions(
    conn: Executor, *, state: MissionState | None = None, limit: int = 100, offset: int = 0
) -> list[MissionRecord]:
    """Missions in creation order (then id), optionally only those in ``state``."""
    _check_page(limit, offset)
    stmt = select(*_missions.c).order_by(_missions.c.created_at, _missions.c.id).limit(limit).offset(offset)
    if state is not None:
        stmt = stmt.where(_missions.c.state == _check_state(state))
    return [_mission(r) for r in conn.execute(stmt)]


def _check_state(state: str) -> str:
    if state not in MISSION_STATES:
        raise ValueError(f"unknown mission state {state!r}: one of {', '.join(MISSION_STATES)}")
    return state


def _raise_missing_or_conflict(conn: Executor, mission_id: str, expected_version: int) -> NoReturn:
    actual = conn.execute(select(_missions.c.version).where(_missions.c.id == mission_id)).scalar_one_or_none()
    if actual is None:
        raise MissionNotFound(mission_id)
    raise VersionConflict(f"mission {mission_id!r}", expected=expected_version, actual=actual)


def update_mission_state(
    conn: Executor,
    mission_id: str,
    state: MissionState,
    *,
    expected_version: int,
    t0_ns: int | None = None,
    time_scale: float | None = None,
    spec: MissionSpec | None = None,
) -> MissionRecord:
    """Set a mission's state (and, if given, its clock: ``t0_ns`` UNIX ns, ``time_scale``, and
    the spec it flies now, e.g. after a re-plan) if it is still at ``expected_version``; bumps
    the version and ``updated_at``.

    The check and the write are one ``UPDATE ... WHERE version = expected``, so of two
    concurrent updaters from the same version exactly one wins. Raises VersionConflict
    (carrying the actual version) or MissionNotFound.
    """
    values: dict[str, Any] = {
        "state": _check_state(state),
        "version": _missions.c.version + 1,
        "updated_at": utc_now(),
    }
    if t0_ns is not None:
        values["t0_ns"] = _check_stamp_ns(t0_ns, "t0_ns")
    if time_scale is not None:
        values["time_scale"] = _check_time_scale(time_scale)
    if spec is not None:
        values.update(
            spec=spec.model_dump(mode="json"), name=spec.name, architecture=spec.architecture, ordering=spec.ordering
        )
    stmt = (
        update(_missions)
        .where(_missions.c.id == mission_id, _missions.c.version == expected_version)
        .values(**values)
        .returning(*_missions.c)
    )
    row = conn.execute(stmt).one_or_none()
    if row is None:
        _raise_missing_or_conflict(conn, mission_id, expected_version)
    return _mission(row)


def delete_mission(conn: Executor, mission_id: str, *, expected_version: int | None = None) -> None:
    """Delete a mission and (by cascade) its ``mission_uavs``; its telemetry and events stay.

    With ``expected_version`` the delete only happens at that version (else VersionConflict).
    Raises MissionNotFound. Whether a mission may be deleted (not while running) is the
    caller's rule.
    """
    stmt = delete(_missions).where(_missions.c.id == mission_id)
    if expected_version is not None:
        stmt = stmt.where(_missions.c.version == expected_version)
    if conn.execute(stmt.returning(_missions.c.id)).one_or_none() is None:
        _raise_missing_or_conflict(conn, mission_id, -1 if expected_version is None else expected_version)


# --- mission_uavs -----------------------------------------------------------------------


def replace_mission_uavs(conn: Executor, mission_id: str, uavs: Sequence[MissionUavRecord]) -> list[MissionUavRecord]:
    """Make ``uavs`` the mission's whole assignment (previous rows are deleted), in one go.

    Checks: valid and distinct UAV ids, slots >= 0 and distinct among active UAVs, no UAV
    listening to itself. An ``assigned_at`` of None becomes now. Raises MissionNotFound.
    Returns the stored assignments in slot order.
    """
    seen: set[str] = set()
    active_slots: set[int] = set()
    for u in uavs:
        validate_id(u.uav_id, what="uav id")
        for n in u.neighbour_ids:
            validate_id(n, what="neighbour id")
        if u.uav_id in seen:
            raise ValueError(f"uav {u.uav_id!r} appears twice in the assignment")
        seen.add(u.uav_id)
        if u.slot < 0:
            raise ValueError(f"uav {u.uav_id!r}: slot must be >= 0, got {u.slot}")
        if u.active and u.slot in active_slots:
            raise ValueError(f"slot {u.slot} is given to two active UAVs")
        if u.active:
            active_slots.add(u.slot)
        if u.uav_id in u.neighbour_ids:
            raise ValueError(f"uav {u.uav_id!r} lists itself as a neighbour")
        if not (math.isfinite(u.spacing_rad) and u.spacing_rad > 0):
            raise ValueError(f"uav {u.uav_id!r}: spacing_rad must be finite and > 0, got {u.spacing_rad}")
    exists = conn.execute(select(_missions.c.id).where(_missions.c.id == mission_id)).one_or_none()
    if exists is None:
        raise MissionNotFound(mission_id)
    now = utc_now()
    stored = [
        MissionUavRecord(
            uav_id=u.uav_id,
            slot=u.slot,
            neighbour_ids=tuple(u.neighbour_ids),
            spacing_rad=u.spacing_rad,
            gap_prev_rad=u.gap_prev_rad,
            gap_next_rad=u.gap_next_rad,
            active=u.active,
            assigned_at=now if u.assigned_at is None else u.assigned_at,
        )
        for u in sorted(uavs, key=lambda u: (u.slot, u.uav_id))
    ]
    conn.execute(delete(_mission_uavs).where(_mission_uavs.c.mission_id == mission_id))
    if stored:
        rows = [
            {
                "mission_id": mission_id,
                "uav_id": u.uav_id,
                "slot": u.slot,
                "neighbour_ids": list(u.neighbour_ids),
                "spacing_rad": u.spacing_rad,
                "gap_prev_rad": u.gap_prev_rad,
                "gap_next_rad": u.gap_next_rad,
                "active": u.active,
                "assigned_at": u.assigned_at,
            }
            for u in stored
        ]
        conn.execute(insert(_mission_uavs), rows)
    return stored


def list_mission_uavs(conn: Executor, mission_id: str) -> list[MissionUavRecord]:
    """A mission's assignments in slot order (empty if none or no such mission)."""
    stmt = (
        select(*_MISSION_UAV_COLUMNS)
        .where(_mission_uavs.c.mission_id == mission_id)
        .order_by(_mission_uavs.c.slot, _mission_uavs.c.uav_id)
    )
    out = []
    for r in conn.execute(stmt):
        m = r._asdict()
        m["neighbour_ids"] = tuple(m["neighbour_ids"])
        out.append(MissionUavRecord(**m))
    return out


# --- uavs -------------------------------------------------------------------------------


def upsert_uavs(conn: Executor, seen: Iterable[UavSeen]) -> int:
    """Record that UAVs were heard: insert new ones, advance ``last_seen_ns``, ``last_mode``
    and ``mission_id`` of known ones. A sighting older than the stored ``last_seen_ns`` never
    rewinds them. Several sightings of one UAV in ``seen`` are folded first (newest wins,
    earliest is ``first_seen_ns`` of a new UAV). Returns the number of distinct UAVs."""
    newest: dict[str, UavSeen] = {}
    first: dict[str, int] = {}
    for s in seen:
        _check_stamp_ns(s.seen_ns, "seen_ns")
        cur = newest.get(s.uav_id)
        if cur is None:
            validate_id(s.uav_id, what="uav id")
            newest[s.uav_id] = s
            first[s.uav_id] = s.seen_ns
        else:
            if s.seen_ns >= cur.seen_ns:
                newest[s.uav_id] = s
            first[s.uav_id] = min(first[s.uav_id], s.seen_ns)
    if not newest:
        return 0
    rows = [
        {"id": s.uav_id, "first_seen_ns": first[s.uav_id], "last_seen_ns": s.seen_ns, "last_mode": s.mode,
         "mission_id": s.mission_id}
        for s in newest.values()
    ]  # fmt: skip
    ins = sqlite.insert(_uavs) if _dialect_name(conn) == "sqlite" else postgresql.insert(_uavs)
    excluded = ins.excluded
    stmt = ins.on_conflict_do_update(
        index_elements=[_uavs.c.id],
        set_={
            "last_seen_ns": excluded.last_seen_ns,
            "last_mode": excluded.last_mode,
            "mission_id": excluded.mission_id,
        },
        where=excluded.last_seen_ns >= _uavs.c.last_seen_ns,
    )
    conn.execute(stmt, rows)
    return len(rows)


def get_uav(conn: Executor, uav_id: str) -> UavRecord | None:
    """The UAV with this id, or None if it was never heard."""
    row = conn.execute(select(*_uavs.c).where(_uavs.c.id == uav_id)).one_or_none()
    return None if row is None else UavRecord(**row._asdict())


def list_uavs(conn: Executor, *, mission_id: str | None = None) -> list[UavRecord]:
    """Every UAV ever heard (or those last reporting ``mission_id``), by id."""
    stmt = select(*_uavs.c).order_by(_uavs.c.id)
    if mission_id is not None:
        stmt = stmt.where(_uavs.c.mission_id == mission_id)
    return [UavRecord(**r._asdict()) for r in conn.execute(stmt)]


# --- events -----------------------------------------------------------------------------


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
    _check_json_finite(detail or {}, "detail")
    return {
        "mission_id": mission_id,
        "type": type,
        "detail": dict(detail or {}),
        "actor": actor,
        "result": result,
        "t_s": t_s,
        "stamp_ns": _check_stamp_ns(time.time_ns() if stamp_ns is None else stamp_ns, "stamp_ns"),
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
    _check_page(limit, offset)
    stmt = stmt.order_by(_events.c.stamp_ns, _events.c.id).limit(limit).offset(offset)
    return [EventRecord(**r._asdict()) for r in conn.execute(stmt)]


# --- api tokens -------------------------------------------------------------------------


def create_token(conn: Executor, name: str, role: ApiRole) -> NewToken:
    """Create a token; the returned :class:`NewToken` holds the plaintext, which is not
    stored anywhere (only a salted hash is) and cannot be recovered later."""
    if role not in API_ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(API_ROLES)}")
    name = name.strip()
    if not 1 <= len(name) <= 200:
        raise ValueError("token name must be 1..200 characters")
    parts = generate_token()
    record = TokenRecord(
        id=parts.token_id, name=name, role=role, created_at=utc_now(), revoked_at=None, last_used_at=None
    )
    conn.execute(
        insert(_tokens).values(
            id=record.id, name=name, role=role, token_hash=hash_secret(parts.secret), created_at=record.created_at
        )
    )
    return NewToken(record=record, plaintext=format_token(parts))


def verify_token(conn: Executor, token: str, *, touch: bool = False) -> ApiRole | None:
    """The role of a valid token; None if it is malformed, unknown, revoked or wrong.
    With ``touch``, a valid token's ``last_used_at`` is set to now."""
    record = lookup_token(conn, token, touch=touch)
    return None if record is None else record.role


def lookup_token(conn: Executor, token: str, *, touch: bool = False) -> TokenRecord | None:
    """The record of a valid, active token (generated or static); None otherwise.

    A ``skr_`` token is looked up by its id; any other string is checked against the active
    static tokens (:mod:`server.store.tokens`; there are a handful at most). With ``touch``,
    the token's ``last_used_at`` is set to now (the returned record holds the old value)."""
    parts = parse_token(token)
    if parts is not None:
        stmt = select(*_TOKEN_COLUMNS, _tokens.c.token_hash).where(_tokens.c.id == parts.token_id)
        rows = [r for r in conn.execute(stmt) if r.revoked_at is None and verify_secret(parts.secret, r.token_hash)]
    elif static_token_problem(token) is None:
        rows = [r for r in conn.execute(_static_rows(active_only=True)) if verify_secret(token, r.token_hash)]
    else:
        return None
    if not rows:
        return None
    record = _token_record(rows[0])
    if touch:
        touch_token(conn, record.id)
    return record


def create_static_token(conn: Executor, token: str, name: str, role: ApiRole) -> TokenRecord:
    """Store an operator-chosen token (e.g. ``SKYRING_ADMIN_TOKEN``), hashed, under a random
    ``static-`` id. ValueError if it cannot be a static token or the name/role is bad;
    :class:`AlreadyExists` if this token is stored already (revoked or not)."""
    problem = static_token_problem(token)
    if problem is not None:
        raise ValueError(f"static token {problem}")
    if role not in API_ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(API_ROLES)}")
    name = name.strip()
    if not 1 <= len(name) <= 200:
        raise ValueError("token name must be 1..200 characters")
    existing = find_static_token(conn, token)
    if existing is not None:
        raise AlreadyExists(f"this static token is stored already as {existing.id!r}")
    record = TokenRecord(
        id=new_static_id(), name=name, role=role, created_at=utc_now(), revoked_at=None, last_used_at=None
    )
    conn.execute(
        insert(_tokens).values(
            id=record.id, name=name, role=role, token_hash=hash_secret(token), created_at=record.created_at
        )
    )
    return record


def find_static_token(conn: Executor, token: str) -> TokenRecord | None:
    """The stored static token equal to ``token``, revoked ones included; None if there is none."""
    if static_token_problem(token) is not None:
        return None
    for row in conn.execute(_static_rows(active_only=False)):
        if verify_secret(token, row.token_hash):
            return _token_record(row)
    return None


def get_token(conn: Executor, token_id: str) -> TokenRecord | None:
    """One token's record (revoked or not), without its hash; None if there is no such id."""
    row = conn.execute(select(*_TOKEN_COLUMNS).where(_tokens.c.id == token_id)).one_or_none()
    return None if row is None else TokenRecord(**row._asdict())


def count_active_admins(conn: Executor) -> int:
    """How many admin tokens are not revoked."""
    stmt = select(func.count()).select_from(_tokens).where(_tokens.c.role == "admin", _tokens.c.revoked_at.is_(None))
    return int(conn.execute(stmt).scalar_one())


def revoke_token(conn: Executor, token_id: str, *, at: datetime | None = None, keep_last_admin: bool = False) -> bool:
    """Revoke a token by id; False if there is no such active token.

    With ``keep_last_admin``, raise :class:`LastAdmin` instead of revoking the only active
    admin token. The active admin rows are locked first (``SELECT ... FOR UPDATE`` on
    PostgreSQL; SQLite serialises writers), so two concurrent revocations cannot both pass the
    check and leave no admin."""
    if keep_last_admin:
        admins = select(_tokens.c.id).where(_tokens.c.role == "admin", _tokens.c.revoked_at.is_(None))
        if list(conn.execute(admins.with_for_update()).scalars()) == [token_id]:
            raise LastAdmin(token_id)
    stmt = (
        update(_tokens)
        .where(_tokens.c.id == token_id, _tokens.c.revoked_at.is_(None))
        .values(revoked_at=utc_now() if at is None else at)
        .returning(_tokens.c.id)
    )
    return conn.execute(stmt).one_or_none() is not None


def touch_token(conn: Executor, token_id: str, *, at: datetime | None = None) -> bool:
    """Set a token's ``last_used_at`` (default now); False if there is no such token."""
    stmt = (
        update(_tokens)
        .where(_tokens.c.id == token_id)
        .values(last_used_at=utc_now() if at is None else at)
        .returning(_tokens.c.id)
    )
    return conn.execute(stmt).one_or_none() is not None


def _static_rows(*, active_only: bool) -> Any:
    static = _tokens.c.id.startswith(STATIC_ID_PREFIX, autoescape=True)
    stmt = select(*_TOKEN_COLUMNS, _tokens.c.token_hash).where(static)
    return stmt.where(_tokens.c.revoked_at.is_(None)) if active_only else stmt.order_by(_tokens.c.created_at)


def _token_record(row: Any) -> TokenRecord:
    return TokenRecord(**{c.name: getattr(row, c.name) for c in _TOKEN_COLUMNS})


def list_tokens(conn: Executor) -> list[TokenRecord]:
    """All tokens (revoked ones included), oldest first, without their hashes."""
    stmt = select(*_TOKEN_COLUMNS).order_by(_tokens.c.created_at, _tokens.c.id)
    return [TokenRecord(**r._asdict()) for r in conn.execute(stmt)]
