"""Repository functions of missions and their UAV assignments (``missions``, ``mission_uavs``).

Conventions of every repository module (:mod:`server.store.repo`): each function takes an
open Session or Connection (``Executor``), never commits, returns frozen records.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final, NoReturn, cast

from sqlalchemy import Table, delete, insert, select, update
from sqlalchemy.exc import IntegrityError

from protocol.clock import check_time_scale
from protocol.keys import new_mission_id, validate_id
from protocol.mission import MissionSpec
from server.store.errors import MissionExists, MissionNotFound, VersionConflict
from server.store.models import MISSION_STATES, Mission, MissionState, MissionUav
from server.store.records import MissionRecord, MissionUavRecord
from server.store.sql import Executor, check_page, check_stamp_ns
from server.store.types import utc_now

__all__ = [
    "DEFAULT_TARGET_ID",
    "create_mission",
    "delete_mission",
    "get_mission",
    "list_mission_uavs",
    "list_missions",
    "new_mission_id",
    "replace_mission_uavs",
    "update_mission_state",
]

DEFAULT_TARGET_ID: Final = "target-1"
"""Target id of a mission created without one (the id ``skyring swarm`` gives its target)."""

_missions = cast(Table, Mission.__table__)
_mission_uavs = cast(Table, MissionUav.__table__)
_MISSION_UAV_COLUMNS: Final = tuple(c for c in _mission_uavs.columns if c.name != "mission_id")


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
        time_scale=check_time_scale(time_scale),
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
    check_page(limit, offset)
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
        values["t0_ns"] = check_stamp_ns(t0_ns, "t0_ns")
    if time_scale is not None:
        values["time_scale"] = check_time_scale(time_scale)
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
