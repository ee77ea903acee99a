"""Request and response of ``POST /missions/{id}/release-preview`` (:mod:`server.services.release_preview`).

Apart from :mod:`server.api.schemas` (which is near the module size limit). Angles in radians
(degrees where named), times in mission seconds counted from the preview.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["PreviewPlanOut", "ReleasePreviewBody", "ReleasePreviewOut"]


class ReleasePreviewBody(BaseModel):
    """The UAVs whose release (or return) is previewed: all of them leave the formation at once."""

    uav_ids: list[Annotated[str, Field(min_length=1, max_length=63)]] = Field(min_length=1, max_length=1000)

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"uav_ids": ["uav-2"]}]})


class PreviewPlanOut(BaseModel):
    """One survivor's place in the previewed formation."""

    uav_id: str
    slot: int = Field(description="0-based position in the formation after the removal")
    neighbour_ids: list[str] = Field(description="UAVs it would listen to (a_ij = 1): chain [ahead], ring [prev, next]")
    changes: bool = Field(description="its slot, neighbours or theta_d change: the re-plan would send it an assign")


class ReleasePreviewOut(BaseModel):
    """The formation a running mission would fly without ``removed``; the mission is not changed."""

    mission_id: str
    plan_version: int = Field(
        description="the formation's plan version the preview was made from (the ``version`` of the "
        "mission.started / mission.replanned events; not the stored record's version)"
    )
    removed: list[str]
    outcome: Literal["replanned", "replan_failed", "aborted"] = Field(
        description="replanned: the survivors fly this formation; replan_failed: they cannot fly the spec (error); "
        "aborted: no UAV would be left, the mission would abort"
    )
    error: str | None = Field(description="the violated condition when outcome is replan_failed")
    t_s: float = Field(description="mission time of the preview (s)")
    slot_ids: list[str] = Field(description="the survivors in slot order")
    theta_d_rad: float | None = Field(description="desired spacing after the removal: 2 pi / n for a ring (rad)")
    theta_d_deg: float | None
    plans: list[PreviewPlanOut]
    graph: dict[str, Any] | None = Field(
        description="the information graph after the removal, as GET /missions/{id}/graph answers it: kind, ids, "
        "adjacency, in_degree, laplacian, eigenvalues ([real, imag]), has_spanning_tree, edges"
    )
    predicted_convergence: dict[str, Any] | None = Field(
        description="docs/control_laws.md §Predicted convergence, from now (s); None for fewer than 2 survivors"
    )
    prediction_from: Literal["current positions", "spec start positions"] | None

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "mission_id": "m-3f2a",
                    "plan_version": 1,
                    "removed": ["uav-3"],
                    "outcome": "replanned",
                    "error": None,
                    "t_s": 42.0,
                    "slot_ids": ["uav-1", "uav-2"],
                    "theta_d_rad": 3.141592653589793,
                    "theta_d_deg": 180.0,
                    "plans": [
                        {"uav_id": "uav-1", "slot": 0, "neighbour_ids": ["uav-2"], "changes": True},
                        {"uav_id": "uav-2", "slot": 1, "neighbour_ids": ["uav-1"], "changes": True},
                    ],
                    "graph": {
                        "kind": "ring",
                        "ids": ["uav-1", "uav-2"],
                        "adjacency": [[0, 1], [1, 0]],
                        "in_degree": [1, 1],
                        "laplacian": [[1.0, -1.0], [-1.0, 1.0]],
                        "eigenvalues": [[0.0, 0.0], [2.0, 0.0]],
                        "has_spanning_tree": True,
                        "edges": [["uav-2", "uav-1"], ["uav-1", "uav-2"]],
                    },
                    "predicted_convergence": {
                        "architecture": "ring",
                        "n": 2,
                        "lambda_min": 2.0,
                        "rate_per_s": 0.0111,
                        "multiplicity": 1,
                        "capture_s": 0.0,
                        "spacing_s": 520.3,
                        "total_s": 520.3,
                        "initial_error_max_deg": 60.0,
                        "stationary_target": True,
                    },
                    "prediction_from": "current positions",
                }
            ]
        }
    )
