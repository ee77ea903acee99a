"""Telemetry indexed by (mission_id, t_s, uav_id) instead of (mission_id, uav_id, t_s).

Samples arrive in mission-time order across the whole fleet, so an index that leads with the time
appends at its right edge, while one that leads with the UAV puts each UAV's newest entry on its own
leaf page and every commit rewrites one page per UAV it touches (insert rates and query times before
and after: docs/capacity.md). A mission-time window over all UAVs (the dashboard's query) is a range
of the new index; one UAV's samples are the same range filtered on the index's third column; per-UAV
ordering is a sort. The index is built when the migration runs (at the server's start), locking the
table for writes meanwhile: on a large PostgreSQL store, run ``skyring db upgrade`` ahead of the upgrade.

Frozen on purpose like 0001: it names the columns instead of importing the models.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_index(op.f("ix_telemetry_mission_id_t_s_uav_id"), "telemetry", ["mission_id", "t_s", "uav_id"])
    op.drop_index(op.f("ix_telemetry_mission_id_uav_id_t_s"), table_name="telemetry")


def downgrade() -> None:
    op.create_index(op.f("ix_telemetry_mission_id_uav_id_t_s"), "telemetry", ["mission_id", "uav_id", "t_s"])
    op.drop_index(op.f("ix_telemetry_mission_id_t_s_uav_id"), table_name="telemetry")
