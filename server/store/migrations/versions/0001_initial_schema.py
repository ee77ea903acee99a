"""Initial schema: missions, mission_uavs, uavs, telemetry, events, api_tokens.

Frozen on purpose: it spells out the types instead of importing the models, so it keeps
creating this revision's schema whatever the models become later.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ID = sa.String(length=64)
_BIGINT_PK = sa.BigInteger().with_variant(sa.Integer(), "sqlite")  # SQLite auto-increments INTEGER only
_UTC = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "missions",
        sa.Column("id", _ID, nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("spec", sa.JSON(), nullable=False),
        sa.Column("architecture", sa.String(length=16), nullable=False),
        sa.Column("ordering", sa.String(length=16), nullable=False),
        sa.Column("t0_ns", sa.BigInteger(), nullable=True),
        sa.Column("time_scale", sa.Double(), nullable=False),
        sa.Column("target_id", _ID, nullable=False),
        sa.Column("created_at", _UTC, nullable=False),
        sa.Column("updated_at", _UTC, nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.CheckConstraint(
            "state IN ('draft', 'assigned', 'running', 'completed', 'aborted')", name=op.f("ck_missions_state")
        ),
        sa.CheckConstraint("architecture IN ('chain', 'ring')", name=op.f("ck_missions_architecture")),
        sa.CheckConstraint("ordering IN ('ccw', 'as_listed')", name=op.f("ck_missions_ordering")),
        sa.CheckConstraint("time_scale > 0", name=op.f("ck_missions_time_scale_positive")),
        sa.CheckConstraint("version >= 1", name=op.f("ck_missions_version_positive")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_missions")),
    )
    op.create_table(
        "mission_uavs",
        sa.Column("mission_id", _ID, nullable=False),
        sa.Column("uav_id", _ID, nullable=False),
        sa.Column("slot", sa.Integer(), nullable=False),
        sa.Column("neighbour_ids", sa.JSON(), nullable=False),
        sa.Column("spacing_rad", sa.Double(), nullable=False),
        sa.Column("gap_prev_rad", sa.Double(), nullable=True),
        sa.Column("gap_next_rad", sa.Double(), nullable=True),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.Column("assigned_at", _UTC, nullable=False),
        sa.CheckConstraint("slot >= 0", name=op.f("ck_mission_uavs_slot_nonnegative")),
        sa.ForeignKeyConstraint(
            ["mission_id"],
            ["missions.id"],
            name=op.f("fk_mission_uavs_mission_id_missions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("mission_id", "uav_id", name=op.f("pk_mission_uavs")),
    )
    op.create_table(
        "uavs",
        sa.Column("id", _ID, nullable=False),
        sa.Column("first_seen_ns", sa.BigInteger(), nullable=False),
        sa.Column("last_seen_ns", sa.BigInteger(), nullable=False),
        sa.Column("last_mode", sa.String(length=16), nullable=False),
        sa.Column("mission_id", _ID, nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_uavs")),
    )
    op.create_index(op.f("ix_uavs_mission_id"), "uavs", ["mission_id"])
    op.create_table(
        "telemetry",
        sa.Column("id", _BIGINT_PK, autoincrement=True, nullable=False),
        sa.Column("mission_id", _ID, nullable=True),
        sa.Column("uav_id", _ID, nullable=False),
        sa.Column("seq", sa.BigInteger(), nullable=False),
        sa.Column("t_s", sa.Double(), nullable=False),
        sa.Column("stamp_ns", sa.BigInteger(), nullable=False),
        sa.Column("received_ns", sa.BigInteger(), nullable=False),
        sa.Column("x_m", sa.Double(), nullable=False),
        sa.Column("y_m", sa.Double(), nullable=False),
        sa.Column("z_m", sa.Double(), nullable=False),
        sa.Column("heading_rad", sa.Double(), nullable=False),
        sa.Column("airspeed_mps", sa.Double(), nullable=False),
        sa.Column("turn_rate_radps", sa.Double(), nullable=False),
        sa.Column("vx_mps", sa.Double(), nullable=False),
        sa.Column("vy_mps", sa.Double(), nullable=False),
        sa.Column("mode", sa.String(length=16), nullable=False),
        sa.Column("slot", sa.Integer(), nullable=True),
        sa.Column("degraded", sa.Boolean(), nullable=False),
        sa.Column("estimate_x_mps", sa.Double(), nullable=False),
        sa.Column("estimate_y_mps", sa.Double(), nullable=False),
        sa.Column("range_m", sa.Double(), nullable=True),
        sa.Column("bearing_rad", sa.Double(), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_telemetry")),
    )
    op.create_index(op.f("ix_telemetry_mission_id_uav_id_t_s"), "telemetry", ["mission_id", "uav_id", "t_s"])
    op.create_table(
        "events",
        sa.Column("id", _BIGINT_PK, autoincrement=True, nullable=False),
        sa.Column("mission_id", _ID, nullable=True),
        sa.Column("type", sa.String(length=64), nullable=False),
        sa.Column("detail", sa.JSON(), nullable=False),
        sa.Column("actor", sa.String(length=200), nullable=True),
        sa.Column("result", sa.Text(), nullable=True),
        sa.Column("t_s", sa.Double(), nullable=True),
        sa.Column("stamp_ns", sa.BigInteger(), nullable=False),
        sa.Column("created_at", _UTC, nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_events")),
    )
    op.create_index(op.f("ix_events_mission_id_stamp_ns_id"), "events", ["mission_id", "stamp_ns", "id"])
    op.create_table(
        "api_tokens",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("token_hash", sa.String(length=200), nullable=False),
        sa.Column("created_at", _UTC, nullable=False),
        sa.Column("revoked_at", _UTC, nullable=True),
        sa.Column("last_used_at", _UTC, nullable=True),
        sa.CheckConstraint("role IN ('viewer', 'operator', 'admin')", name=op.f("ck_api_tokens_role")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_tokens")),
    )


def downgrade() -> None:
    op.drop_table("api_tokens")
    op.drop_index(op.f("ix_events_mission_id_stamp_ns_id"), table_name="events")
    op.drop_table("events")
    op.drop_index(op.f("ix_telemetry_mission_id_uav_id_t_s"), table_name="telemetry")
    op.drop_table("telemetry")
    op.drop_index(op.f("ix_uavs_mission_id"), table_name="uavs")
    op.drop_table("uavs")
    op.drop_table("mission_uavs")
    op.drop_table("missions")
