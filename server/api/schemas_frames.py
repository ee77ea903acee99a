"""Response models of the replay routes: ``GET /missions/{id}/telemetry/span`` and ``.../telemetry/frames``.

Apart from :mod:`server.api.schemas` (which is near the module size limit). Units: mission
seconds ``t_s``, ENU metres, radians from +x counter-clockwise, m/s, rad/s.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["TelemetryFramesOut", "TelemetrySpanOut"]


class TelemetrySpanOut(BaseModel):
    """The stored time span of a mission's telemetry (None, 0, [] when nothing is stored)."""

    mission_id: str
    first_t_s: float | None
    last_t_s: float | None
    samples: int
    uav_ids: list[str] = Field(description="every UAV with a stored sample, sorted")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "mission_id": "m-3f2a",
                    "first_t_s": -1.0,
                    "last_t_s": 600.0,
                    "samples": 24040,
                    "uav_ids": ["uav-1", "uav-2", "uav-3", "uav-4"],
                }
            ]
        }
    )


class TelemetryFramesOut(BaseModel):
    """Aligned frames: frame k is mission time ``t_s[k] = since_s + k * step_s``; ``columns[name][u][k]``
    is the value of UAV ``uav_ids[u]``'s newest sample within half a step of it (null: none)."""

    mission_id: str
    step_s: float
    since_s: float | None
    until_s: float | None = Field(description="the last frame's time (the window may be cut: see next_since_s)")
    first_t_s: float | None = Field(description="the stored span")
    last_t_s: float | None
    uav_ids: list[str]
    t_s: list[float]
    columns: dict[str, list[list[Any]]] = Field(
        description="x_m, y_m, z_m, heading_rad, airspeed_mps, turn_rate_radps, range_m, bearing_rad, slot, "
        "degraded, mode; each a list per UAV of a list per frame"
    )
    next_since_s: float | None = Field(description="where the next page starts when the answer was cut (bytes)")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "mission_id": "m-3f2a",
                    "step_s": 0.5,
                    "since_s": 10.0,
                    "until_s": 10.5,
                    "first_t_s": -1.0,
                    "last_t_s": 600.0,
                    "uav_ids": ["uav-1"],
                    "t_s": [10.0, 10.5],
                    "columns": {"x_m": [[291.4, 288.0]], "y_m": [[-72.6, -62.3]], "mode": [["tracking", "tracking"]]},
                    "next_since_s": 11.0,
                }
            ]
        }
    )
