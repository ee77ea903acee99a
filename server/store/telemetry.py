"""Telemetry rows: building them from states, the writer's fast insert, and the queries (DESIGN §6).

Re-exported by :mod:`server.store.repo` (the store's one repository); the same rules hold: every
function takes an open ``Session`` or ``Connection`` and never commits.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from itertools import chain
from typing import TYPE_CHECKING, Any, Final, NamedTuple, cast

from sqlalchemy import (
    ColumnElement,
    Connection,
    Float,
    Integer,
    Select,
    Table,
    case,
    distinct,
    func,
    insert,
    or_,
    select,
)
from sqlalchemy import cast as sql_cast

from protocol.messages import UavState
from protocol.telemetry import TELEMETRY_COLUMNS
from server.store.decimate import decimation_stride
from server.store.models import Telemetry
from server.store.records import SeqCoverage, TelemetrySample
from server.store.sql import Executor, eq_or_null

if TYPE_CHECKING:
    import psycopg

__all__ = [
    "FRAME_COLUMNS",
    "SEQ_SEED_ROWS",
    "SQLITE_ROWS_PER_INSERT",
    "TELEMETRY_COLUMNS",
    "TelemetrySpan",
    "insert_telemetry",
    "insert_telemetry_values",
    "iter_telemetry",
    "newest_seqs",
    "seq_coverage",
    "telemetry_count_by_uav",
    "telemetry_frame_rows",
    "telemetry_row",
    "telemetry_rows",
    "telemetry_span",
    "telemetry_values",
]

_telemetry = cast(Table, Telemetry.__table__)

_ORDERS: Final = {
    "the telemetry table": tuple(c.name for c in _telemetry.columns if c.name != "id"),
    "TelemetrySample": tuple(f.name for f in dataclasses.fields(TelemetrySample)),
}
for _what, _order in _ORDERS.items():  # each must follow the one definition (protocol.telemetry)
    if _order != TELEMETRY_COLUMNS:
        raise RuntimeError(f"{_what} has the columns {_order}, not TELEMETRY_COLUMNS {TELEMETRY_COLUMNS}")


def telemetry_row(state: UavState, *, received_ns: int, mission_id: str | None) -> dict[str, Any]:
    """The ``telemetry`` row for one received state (``received_ns``: UNIX ns at arrival)."""
    return {
        "mission_id": mission_id,
        "uav_id": state.uav_id,
        "seq": state.seq,
        "t_s": state.t_s,
        "stamp_ns": state.stamp_ns,
        "received_ns": received_ns,
        "x_m": state.x_m,
        "y_m": state.y_m,
        "z_m": state.z_m,
        "heading_rad": state.heading_rad,
        "airspeed_mps": state.airspeed_mps,
        "turn_rate_radps": state.turn_rate_radps,
        "vx_mps": state.vx_mps,
        "vy_mps": state.vy_mps,
        "mode": state.mode,
        "slot": state.slot,
        "degraded": state.degraded,
        "estimate_x_mps": state.estimate_x_mps,
        "estimate_y_mps": state.estimate_y_mps,
        "range_m": state.range_m,
        "bearing_rad": state.bearing_rad,
    }


def telemetry_values(state: UavState, *, received_ns: int, mission_id: str | None) -> tuple[Any, ...]:
    """The ``telemetry`` row for one received state as a tuple in :data:`TELEMETRY_COLUMNS` order
    (the fast path of :func:`insert_telemetry_values`; same values as :func:`telemetry_row`)."""
    return (
        mission_id, state.uav_id, state.seq, state.t_s, state.stamp_ns, received_ns, state.x_m, state.y_m,
        state.z_m, state.heading_rad, state.airspeed_mps, state.turn_rate_radps, state.vx_mps, state.vy_mps,
        state.mode, state.slot, state.degraded, state.estimate_x_mps, state.estimate_y_mps, state.range_m,
        state.bearing_rad,
    )  # fmt: skip


_insert_sql_cache: dict[tuple[str, str, int], str] = {}
SQLITE_ROWS_PER_INSERT: Final = 256
"""Rows per multi-row ``INSERT`` on SQLite (21 columns: 5376 parameters, under SQLite's 32766)."""


def _telemetry_insert_sql(conn: Connection, n_rows: int) -> str:
    """``INSERT INTO telemetry (...) VALUES (?, ...)[, (?, ...)]*`` for ``n_rows`` rows, in the
    driver's own parameter style (cached)."""
    dialect = conn.dialect
    key = (dialect.name, dialect.paramstyle, n_rows)
    sql = _insert_sql_cache.get(key)
    if sql is None:
        mark = {"qmark": "?", "format": "%s", "pyformat": "%s"}.get(dialect.paramstyle)
        if mark is None:
            raise ValueError(f"unsupported DBAPI paramstyle {dialect.paramstyle!r} for the telemetry fast path")
        quote = dialect.identifier_preparer.quote
        cols = ", ".join(quote(c) for c in TELEMETRY_COLUMNS)
        group = "(" + ", ".join([mark] * len(TELEMETRY_COLUMNS)) + ")"
        sql = f"INSERT INTO {quote(_telemetry.name)} ({cols}) VALUES " + ", ".join([group] * n_rows)
        _insert_sql_cache[key] = sql
    return sql


def insert_telemetry_values(conn: Connection, rows: Sequence[tuple[Any, ...]]) -> int:
    """Insert telemetry rows (from :func:`telemetry_values`) in the caller's transaction; returns the count.

    The ground station's hot path, with plain tuples and none of Core's per-row parameter
    processing (every column is a plain int, float, str, bool or None):

    * SQLite: multi-row ``INSERT ... VALUES (...), (...)`` of up to :data:`SQLITE_ROWS_PER_INSERT`
      rows (the rest of a batch in powers of two). pysqlite releases and re-takes the GIL
      around every statement step, so an ``executemany`` of 500 rows hands the GIL away 500
      times, and on a busy server each time can cost a thread switch interval (5 ms). One
      statement per 256 rows hands it away once.
    * PostgreSQL (psycopg 3): ``COPY telemetry (...) FROM STDIN`` on the transaction's own
      connection — one stream instead of one bound statement per row (bench/store.py, 4000 UAVs:
      28 k rows/s with the driver's executemany).
    """
    if not rows:
        return 0
    if conn.dialect.name == "postgresql":
        _copy_telemetry(conn, rows)
        return len(rows)
    if conn.dialect.name != "sqlite":
        conn.exec_driver_sql(_telemetry_insert_sql(conn, 1), list(rows))
        return len(rows)
    i, n = 0, len(rows)
    while i < n:
        # Full chunks, then the rest in powers of two: at most 9 distinct statements, all of
        # them kept in pysqlite's statement cache.
        left = n - i
        size = SQLITE_ROWS_PER_INSERT if left >= SQLITE_ROWS_PER_INSERT else 1 << (left.bit_length() - 1)
        chunk = rows[i : i + size]
        conn.exec_driver_sql(_telemetry_insert_sql(conn, size), tuple(chain.from_iterable(chunk)))
        i += size
    return n


def _copy_telemetry(conn: Connection, rows: Sequence[tuple[Any, ...]]) -> None:
    """Stream ``rows`` into ``telemetry`` with COPY, inside the caller's transaction (psycopg 3)."""
    quote = conn.dialect.identifier_preparer.quote
    sql = f"COPY {quote(_telemetry.name)} ({', '.join(quote(c) for c in TELEMETRY_COLUMNS)}) FROM STDIN"
    driver = cast("psycopg.Connection[Any]", conn.connection.driver_connection)
    with driver.cursor() as cur, cur.copy(sql) as copy:
        for row in rows:
            copy.write_row(row)


def insert_telemetry(conn: Executor, rows: Sequence[Mapping[str, Any]]) -> int:
    """Insert telemetry rows (from :func:`telemetry_row`) as one executemany; returns the count."""
    if rows:
        conn.execute(insert(_telemetry), list(rows))
    return len(rows)


def _telemetry_window(
    mission_id: str | None, uav_id: str | None, since_s: float | None, until_s: float | None
) -> list[ColumnElement[bool]]:
    """The WHERE terms of a telemetry query: a mission (None: no mission), one UAV, a mission-time window."""
    t = _telemetry
    where = [eq_or_null(t.c.mission_id, mission_id)]
    if uav_id is not None:
        where.append(t.c.uav_id == uav_id)
    if since_s is not None:
        where.append(t.c.t_s >= since_s)
    if until_s is not None:
        where.append(t.c.t_s <= until_s)
    return where


def _telemetry_in_order(where: list[ColumnElement[bool]]) -> Select[Any]:
    """Every column of the matching samples, ordered by UAV, mission time, seq, arrival."""
    t = _telemetry
    return select(*(t.c[n] for n in TELEMETRY_COLUMNS)).where(*where).order_by(t.c.uav_id, t.c.t_s, t.c.seq, t.c.id)


def telemetry_rows(
    conn: Executor,
    mission_id: str | None,
    uav_id: str | None = None,
    since_s: float | None = None,
    until_s: float | None = None,
    max_points: int | None = None,
) -> list[TelemetrySample]:
    """A mission's samples ordered by UAV, then mission time (then seq, then arrival).

    Filters: one ``uav_id``; ``since_s <= t_s <= until_s`` (mission seconds). With
    ``max_points`` (>= 2) each UAV is decimated on its own, in the database, by the rule of
    :mod:`server.store.decimate`: a UAV with more than ``max_points`` samples in the window
    keeps every s-th sample, s = ceil((n - 1) / (max_points - 1)), plus always its first and
    last sample, so it returns at most ``max_points``. UAVs with fewer are returned whole.
    """
    t = _telemetry
    where = _telemetry_window(mission_id, uav_id, since_s, until_s)
    if max_points is None:
        stmt = _telemetry_in_order(where)
    else:
        decimation_stride(0, max_points)  # validates max_points
        position = func.row_number().over(partition_by=t.c.uav_id, order_by=(t.c.t_s, t.c.seq, t.c.id))
        total = func.count().over(partition_by=t.c.uav_id)
        ranked = select(t, position.label("pos"), total.label("n")).where(*where).subquery()
        # ceil((n - 1) / (m - 1)) in integer arithmetic: (n - 1 + m - 2) // (m - 1).
        stride = case((ranked.c.n <= max_points, 1), else_=(ranked.c.n + (max_points - 3)) // (max_points - 1))
        keep = or_((ranked.c.pos - 1) % stride == 0, ranked.c.pos == ranked.c.n)
        stmt = (
            select(*(ranked.c[n] for n in TELEMETRY_COLUMNS))
            .where(keep)
            .order_by(ranked.c.uav_id, ranked.c.t_s, ranked.c.seq, ranked.c.id)
        )
    return [TelemetrySample(*r) for r in conn.execute(stmt)]


def iter_telemetry(
    conn: Connection,
    mission_id: str | None,
    uav_id: str | None = None,
    since_s: float | None = None,
    until_s: float | None = None,
    *,
    chunk_rows: int = 5000,
) -> Iterator[tuple[Any, ...]]:
    """Every sample of a mission as tuples of :data:`TELEMETRY_COLUMNS`, in the order of
    :func:`telemetry_rows`, streamed from the database ``chunk_rows`` at a time (a server-side
    cursor on PostgreSQL), so an export never holds the whole mission in memory."""
    stmt = _telemetry_in_order(_telemetry_window(mission_id, uav_id, since_s, until_s))
    result = conn.execution_options(yield_per=chunk_rows).execute(stmt)
    for row in result:
        yield tuple(row)


SEQ_SEED_ROWS: Final = 100_000
"""How far back :func:`newest_seqs` looks (rows): 10 s of 1000 UAVs at 10 Hz, 2 s of 5000; every
UAV heard in the last moments before a stop is in it, and reading it costs ~0.1 s at a start."""


def newest_seqs(conn: Executor, rows: int = SEQ_SEED_ROWS) -> dict[str, int]:
    """Per UAV, the ``seq`` of its newest stored sample among the last ``rows`` rows stored (those
    whose id is within ``rows`` of the highest: fewer where ids skip, as PostgreSQL's may).

    "Newest" is insertion order (the ``id`` primary key: the writer inserts a batch in arrival
    order), so a UAV's entry is the ``seq`` its previous ingest had last taken in, even when its
    agent restarted its numbering within those rows. A restarted ingest seeds its seq counter with
    it (:class:`server.ingest.states.SeqCounter`), so the samples it never received are counted as
    gaps (docs/operations.md). A range of the primary key and one group: the cost is bounded by
    ``rows``, whatever the size of the table."""
    if rows < 1:
        raise ValueError(f"rows must be >= 1, got {rows}")
    t = _telemetry
    top = conn.execute(select(func.max(t.c.id))).scalar_one_or_none()
    if top is None:
        return {}
    newest = select(func.max(t.c.id)).where(t.c.id > top - rows).group_by(t.c.uav_id).scalar_subquery()
    return {uav: int(seq) for uav, seq in conn.execute(select(t.c.uav_id, t.c.seq).where(t.c.id.in_(newest)))}


def telemetry_count_by_uav(conn: Executor, mission_id: str | None) -> dict[str, int]:
    """Number of stored samples (duplicates included) per UAV of a mission."""
    t = _telemetry
    stmt = select(t.c.uav_id, func.count()).where(eq_or_null(t.c.mission_id, mission_id)).group_by(t.c.uav_id)
    return {uav: int(n) for uav, n in conn.execute(stmt)}


def seq_coverage(conn: Executor, mission_id: str | None, uav_id: str) -> SeqCoverage:
    """(min seq, max seq, rows, distinct seqs) stored for one UAV in a mission, so a caller
    can check that every sample arrived (:attr:`SeqCoverage.complete`)."""
    t = _telemetry
    stmt = select(func.min(t.c.seq), func.max(t.c.seq), func.count(), func.count(distinct(t.c.seq))).where(
        eq_or_null(t.c.mission_id, mission_id), t.c.uav_id == uav_id
    )
    lo, hi, n, d = conn.execute(stmt).one()
    return SeqCoverage(lo, hi, int(n), int(d))


FRAME_COLUMNS: Final[tuple[str, ...]] = ("x_m", "y_m", "z_m", "heading_rad", "airspeed_mps", "turn_rate_radps",
                                         "range_m", "bearing_rad", "slot", "degraded", "mode")  # fmt: skip
"""The columns of an aligned replay frame (:func:`telemetry_frame_rows`)."""


class TelemetrySpan(NamedTuple):
    """The stored time span of a mission's telemetry: first and last ``t_s`` (s; None when
    nothing is stored), the rows, and the UAVs heard (sorted)."""

    first_t_s: float | None
    last_t_s: float | None
    samples: int
    uav_ids: list[str]


def telemetry_span(conn: Executor, mission_id: str | None) -> TelemetrySpan:
    """The stored span of a mission's telemetry (one aggregate and one DISTINCT over its rows)."""
    t = _telemetry
    where = eq_or_null(t.c.mission_id, mission_id)
    lo, hi, n = conn.execute(select(func.min(t.c.t_s), func.max(t.c.t_s), func.count()).where(where)).one()
    uavs = [u for (u,) in conn.execute(select(t.c.uav_id).where(where).distinct().order_by(t.c.uav_id))]
    return TelemetrySpan(lo, hi, int(n), uavs)


def telemetry_frame_rows(
    conn: Connection, mission_id: str | None, since_s: float, step_s: float, n_frames: int
) -> list[tuple[Any, ...]]:
    """The samples of aligned frames: frame k (0 <= k < ``n_frames``) is mission time
    ``since_s + k * step_s`` and holds, per UAV, its newest sample (by ``t_s``, ``seq``, arrival)
    within half a step of it, ``t_s`` in [T_k - step/2, T_k + step/2). Rows are
    ``(k, uav_id, *FRAME_COLUMNS)`` in (k, uav_id) order, at most one per UAV and frame; a UAV
    with no sample near T_k has no row for k. The rounding to the nearest frame is done in the
    database (floor on PostgreSQL; a cast of a value >= 0 on SQLite, which truncates)."""
    if not (step_s > 0 and n_frames >= 1):
        raise ValueError(f"step_s must be > 0 and n_frames >= 1, not {step_s}, {n_frames}")
    t = _telemetry
    lo = since_s - step_s / 2
    hi = since_s + (n_frames - 0.5) * step_s
    pos = (t.c.t_s - lo) / step_s  # >= 0 in the window
    k = func.floor(pos) if conn.dialect.name == "postgresql" else sql_cast(pos, Integer)
    frame = sql_cast(k, Integer).label("k")
    newest = func.row_number().over(
        partition_by=(t.c.uav_id, frame), order_by=(t.c.t_s.desc(), t.c.seq.desc(), t.c.id.desc())
    )
    where = [eq_or_null(t.c.mission_id, mission_id), t.c.t_s >= sql_cast(lo, Float), t.c.t_s < sql_cast(hi, Float)]
    ranked = select(frame, t.c.uav_id, *(t.c[n] for n in FRAME_COLUMNS), newest.label("r")).where(*where).subquery()
    stmt = (
        select(ranked.c.k, ranked.c.uav_id, *(ranked.c[n] for n in FRAME_COLUMNS))
        .where(ranked.c.r == 1, ranked.c.k < n_frames)
        .order_by(ranked.c.k, ranked.c.uav_id)
    )
    return [tuple(r) for r in conn.execute(stmt)]
