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

The functions live in one module per resource and are re-exported here, so callers write
``from server.store import repo`` and ``repo.<function>`` and ``repo`` stays the one place to
look: :mod:`~server.store.missions` (missions and their UAV assignments),
:mod:`~server.store.uavs`, :mod:`~server.store.events`, :mod:`~server.store.api_tokens`,
:mod:`~server.store.telemetry`; the shared checks and ``Executor`` in :mod:`~server.store.sql`.
"""

from __future__ import annotations

from server.store.api_tokens import (
    count_active_admins,
    create_static_token,
    create_token,
    find_static_token,
    get_token,
    list_tokens,
    lookup_token,
    revoke_token,
    touch_token,
    verify_token,
)
from server.store.events import append_event, append_events, list_events, list_events_of_type
from server.store.missions import (
    DEFAULT_TARGET_ID,
    create_mission,
    delete_mission,
    get_mission,
    list_mission_uavs,
    list_missions,
    new_mission_id,
    replace_mission_uavs,
    update_mission_state,
)
from server.store.sql import MAX_PAGE, Executor
from server.store.telemetry import (
    FRAME_COLUMNS,
    SEQ_SEED_ROWS,
    SQLITE_ROWS_PER_INSERT,
    TELEMETRY_COLUMNS,
    TelemetrySpan,
    insert_telemetry,
    insert_telemetry_values,
    iter_telemetry,
    newest_seqs,
    seq_coverage,
    telemetry_count_by_uav,
    telemetry_frame_rows,
    telemetry_row,
    telemetry_rows,
    telemetry_span,
    telemetry_values,
)
from server.store.uavs import get_uav, list_uavs, upsert_uavs

__all__ = [
    "DEFAULT_TARGET_ID",
    "FRAME_COLUMNS",
    "MAX_PAGE",
    "SEQ_SEED_ROWS",
    "SQLITE_ROWS_PER_INSERT",
    "TELEMETRY_COLUMNS",
    "Executor",
    "TelemetrySpan",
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
    "newest_seqs",
    "replace_mission_uavs",
    "revoke_token",
    "seq_coverage",
    "telemetry_count_by_uav",
    "telemetry_frame_rows",
    "telemetry_row",
    "telemetry_rows",
    "telemetry_span",
    "telemetry_values",
    "touch_token",
    "update_mission_state",
    "upsert_uavs",
    "verify_token",
]
