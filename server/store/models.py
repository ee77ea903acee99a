"""SQLAlchemy 2 declarative models: the store's schema (DESIGN §6).

Tables: ``missions``, ``mission_uavs``, ``uavs``, ``telemetry``, ``events``, ``api_tokens``.
Only portable types are used (``JSON``, ``BigInteger``, ``Double``, aware UTC datetimes), so
the same schema runs on SQLite and PostgreSQL; the Alembic migrations in
``server/store/migrations`` create exactly this schema (checked by the tests).

Units and clocks follow STYLE: ``*_ns`` columns are UNIX-epoch nanoseconds (wall clock),
``t_s`` is mission time in seconds, positions are local ENU metres of the mission, angles
radians from +x counter-clockwise, speeds m/s. ``*_at`` columns are aware UTC datetimes.

Constraint and index names come from one naming convention (:data:`NAMING_CONVENTION`) so
that migrations can refer to them on every backend.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Final, Literal, TypeAlias

from sqlalchemy import JSON, BigInteger, CheckConstraint, Double, ForeignKey, Index, MetaData, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from server.store.types import BIGINT_PK, UtcDateTime, utc_now

__all__ = [
    "API_ROLES",
    "ARCHITECTURES",
    "MISSION_STATES",
    "NAMING_CONVENTION",
    "ORDERINGS",
    "ApiRole",
    "ApiToken",
    "Base",
    "Event",
    "Mission",
    "MissionState",
    "MissionUav",
    "Telemetry",
    "Uav",
]

MissionState: TypeAlias = Literal["draft", "assigned", "running", "completed", "aborted"]
MISSION_STATES: Final[tuple[MissionState, ...]] = ("draft", "assigned", "running", "completed", "aborted")
ApiRole: TypeAlias = Literal["viewer", "operator", "admin"]
API_ROLES: Final[tuple[ApiRole, ...]] = ("viewer", "operator", "admin")
"""Token roles, least to most privileged."""
ARCHITECTURES: Final = ("chain", "ring")
ORDERINGS: Final = ("ccw", "as_listed")

ID_LENGTH: Final = 64
"""Column width for ids (the id rule allows 63 characters, docs/wire.md §1)."""

NAMING_CONVENTION: Final = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class Base(DeclarativeBase):
    """Declarative base: one :class:`MetaData` with the naming convention."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {  # noqa: RUF012 (SQLAlchemy reads this class attribute)
        float: Double(),
        datetime: UtcDateTime(),
        dict[str, Any]: JSON(),
        list[str]: JSON(),
    }


class Mission(Base):
    """A mission: its :class:`~protocol.mission.MissionSpec` (as JSON) and its lifecycle.

    ``state``: draft → assigned → running → completed | aborted (transitions are the
    formation manager's business; the store only checks the value). ``t0_ns``: the mission
    epoch (UNIX ns), set when the clock is fixed; ``time_scale``: mission seconds per wall
    second (DESIGN §7). ``version`` starts at 1 and is bumped by every update, for
    optimistic concurrency.
    """

    __tablename__ = "missions"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    state: Mapped[MissionState] = mapped_column(String(16), default="draft")
    spec: Mapped[dict[str, Any]]
    architecture: Mapped[str] = mapped_column(String(16))
    ordering: Mapped[str] = mapped_column(String(16))
    t0_ns: Mapped[int | None] = mapped_column(BigInteger)
    time_scale: Mapped[float] = mapped_column(default=1.0)
    target_id: Mapped[str] = mapped_column(String(ID_LENGTH))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    updated_at: Mapped[datetime] = mapped_column(default=utc_now, onupdate=utc_now)
    version: Mapped[int] = mapped_column(default=1)

    __table_args__ = (
        CheckConstraint(_in("state", MISSION_STATES), name="state"),
        CheckConstraint(_in("architecture", ARCHITECTURES), name="architecture"),
        CheckConstraint(_in("ordering", ORDERINGS), name="ordering"),
        CheckConstraint("time_scale > 0", name="time_scale_positive"),
        CheckConstraint("version >= 1", name="version_positive"),
    )


class MissionUav(Base):
    """One UAV's place in a mission: slot (0-based), the neighbours it listens to
    (a_ij = 1, ids in order: chain ``[ahead]``, ring ``[previous, next]``), the desired
    spacing θ_d (rad) and, for a ring, the continuous gaps at assignment (rad,
    CONTROL_SPEC §9.2). ``active`` is false once the UAV left the formation (lost,
    released). The primary key (mission_id, uav_id) makes the pair unique."""

    __tablename__ = "mission_uavs"

    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), primary_key=True)
    uav_id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    slot: Mapped[int]
    neighbour_ids: Mapped[list[str]]
    spacing_rad: Mapped[float]
    gap_prev_rad: Mapped[float | None]
    gap_next_rad: Mapped[float | None]
    active: Mapped[bool] = mapped_column(default=True)
    assigned_at: Mapped[datetime] = mapped_column(default=utc_now)

    __table_args__ = (CheckConstraint("slot >= 0", name="slot_nonnegative"),)


class Uav(Base):
    """A UAV the ground station has heard from: first and last state received (wall clock,
    UNIX ns), the mode it last reported and the mission it last reported (not a foreign
    key: an agent may still carry the id of a mission this store never had)."""

    __tablename__ = "uavs"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    first_seen_ns: Mapped[int] = mapped_column(BigInteger)
    last_seen_ns: Mapped[int] = mapped_column(BigInteger)
    last_mode: Mapped[str] = mapped_column(String(16))
    mission_id: Mapped[str | None] = mapped_column(String(ID_LENGTH), index=True)


class Telemetry(Base):
    """One row per received ``UavState`` sample (docs/wire.md §3), plus ``received_ns``, the
    ground station's wall clock (UNIX ns) when the sample arrived.

    Duplicates (same uav_id, seq, stamp_ns) are stored and counted: there is no unique
    constraint, so ingest never pays for one. One index, ``ix_telemetry_mission_id_t_s_uav_id``
    (mission_id, t_s, uav_id), serves every query of the store: a mission-time window is a
    range of it, one UAV is that range filtered on its third column. It leads with the time
    because samples arrive in time order across the fleet, so inserts append at its right
    edge; led by the UAV, each commit rewrote one leaf page per UAV (migration 0002 has the
    numbers). A separate single-column index would only slow inserts.
    """

    __tablename__ = "telemetry"

    id: Mapped[int] = mapped_column(BIGINT_PK, primary_key=True, autoincrement=True)
    mission_id: Mapped[str | None] = mapped_column(String(ID_LENGTH))
    uav_id: Mapped[str] = mapped_column(String(ID_LENGTH))
    seq: Mapped[int] = mapped_column(BigInteger)
    t_s: Mapped[float]
    stamp_ns: Mapped[int] = mapped_column(BigInteger)
    received_ns: Mapped[int] = mapped_column(BigInteger)
    x_m: Mapped[float]
    y_m: Mapped[float]
    z_m: Mapped[float]
    heading_rad: Mapped[float]
    airspeed_mps: Mapped[float]
    turn_rate_radps: Mapped[float]
    vx_mps: Mapped[float]
    vy_mps: Mapped[float]
    mode: Mapped[str] = mapped_column(String(16))
    slot: Mapped[int | None]
    degraded: Mapped[bool]
    estimate_x_mps: Mapped[float]
    estimate_y_mps: Mapped[float]
    range_m: Mapped[float | None]
    bearing_rad: Mapped[float | None]

    __table_args__ = (Index(None, "mission_id", "t_s", "uav_id"),)


class Event(Base):
    """An audited event: alerts, re-plans, commands (who sent it, what came back).

    ``type`` e.g. ``mission.started``, ``uav.lost``, ``command.hold``; ``detail`` free JSON;
    ``actor`` who caused it (token name, ``formation-manager``, ...); ``result`` the outcome
    (``ack``, a refusal reason, ...); ``t_s`` mission time if any; ``stamp_ns`` when it
    happened (UNIX ns); ``created_at`` when it was stored. Events are listed in
    (stamp_ns, id) order. ``mission_id`` is not a foreign key so the audit trail survives
    the deletion of its mission.
    """

    __tablename__ = "events"

    id: Mapped[int] = mapped_column(BIGINT_PK, primary_key=True, autoincrement=True)
    mission_id: Mapped[str | None] = mapped_column(String(ID_LENGTH))
    type: Mapped[str] = mapped_column(String(64))
    detail: Mapped[dict[str, Any]]
    actor: Mapped[str | None] = mapped_column(String(200))
    result: Mapped[str | None] = mapped_column(Text)
    t_s: Mapped[float | None]
    stamp_ns: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)

    __table_args__ = (Index(None, "mission_id", "stamp_ns", "id"),)


class ApiToken(Base):
    """An API token. ``id`` is the token's public, non-secret part (it is embedded in the
    token string and used for lookup); ``token_hash`` is a salted hash of the secret part
    (:mod:`server.store.tokens`); the plaintext is never stored."""

    __tablename__ = "api_tokens"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    role: Mapped[ApiRole] = mapped_column(String(16))
    token_hash: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    revoked_at: Mapped[datetime | None]
    last_used_at: Mapped[datetime | None]

    __table_args__ = (CheckConstraint(_in("role", API_ROLES), name="role"),)
