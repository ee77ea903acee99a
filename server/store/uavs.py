"""Repository functions of the UAVs ever heard (``uavs``): sightings folded in, listings.

Conventions: :mod:`server.store.repo` (an ``Executor`` in, no commit, frozen records out).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import cast

from sqlalchemy import Table, select
from sqlalchemy.dialects import postgresql, sqlite

from protocol.keys import validate_id
from server.store.models import Uav
from server.store.records import UavRecord, UavSeen
from server.store.sql import Executor, check_stamp_ns, dialect_name

__all__ = ["get_uav", "list_uavs", "upsert_uavs"]

_uavs = cast(Table, Uav.__table__)


def upsert_uavs(conn: Executor, seen: Iterable[UavSeen]) -> int:
    """Record that UAVs were heard: insert new ones, advance ``last_seen_ns``, ``last_mode``
    and ``mission_id`` of known ones. A sighting older than the stored ``last_seen_ns`` never
    rewinds them. Several sightings of one UAV in ``seen`` are folded first (newest wins,
    earliest is ``first_seen_ns`` of a new UAV). Returns the number of distinct UAVs."""
    newest: dict[str, UavSeen] = {}
    first: dict[str, int] = {}
    for s in seen:
        check_stamp_ns(s.seen_ns, "seen_ns")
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
    ins = sqlite.insert(_uavs) if dialect_name(conn) == "sqlite" else postgresql.insert(_uavs)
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
