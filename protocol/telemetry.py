"""The telemetry row: one received :class:`~protocol.messages.UavState` as the ground station
stores and exports it (DESIGN §6; docs/api.md, ``GET /api/v1/missions/{id}/telemetry(.csv)``).

:data:`TELEMETRY_COLUMNS` is the one definition of the columns and their order: the header and
column order of the CSV export, the keys of the JSON rows, the ``telemetry`` table of the store
(:class:`server.store.models.Telemetry`, checked against it on import), the positional tuples of
the writer's fast insert and :class:`server.store.records.TelemetrySample`. Every column is a
field of ``UavState`` (same name, same unit; all but the envelope's ``v``) except
``received_ns``, the ground station's wall clock (UNIX ns) when the sample arrived.
"""

from __future__ import annotations

from typing import Final

__all__ = ["TELEMETRY_COLUMNS"]

TELEMETRY_COLUMNS: Final[tuple[str, ...]] = (
    "mission_id", "uav_id", "seq", "t_s", "stamp_ns", "received_ns", "x_m", "y_m", "z_m", "heading_rad",
    "airspeed_mps", "turn_rate_radps", "vx_mps", "vy_mps", "mode", "slot", "degraded", "estimate_x_mps",
    "estimate_y_mps", "range_m", "bearing_rad",
)  # fmt: skip
"""Columns of a telemetry row, in order (module docstring)."""
