"""``POST /api/v1/feasibility``: validate a MissionSpec without creating it (DESIGN §3, §5; CONTROL_SPEC §8)."""

from __future__ import annotations

import math
from typing import Annotated, Any

from fastapi import APIRouter, Body
from pydantic import ValidationError

from protocol.errors import field_errors
from protocol.mission import MissionSpec, slot_ids
from server.api.auth import Viewer
from server.api.errors import ERROR_RESPONSES
from server.api.routes.missions import SPEC_EXAMPLE
from server.api.schemas import FeasibilityOut
from server.services.convergence import predicted_convergence

__all__ = ["router"]

router = APIRouter(prefix="/api/v1", tags=["feasibility"], responses={401: ERROR_RESPONSES[401]})


@router.post(
    "/feasibility",
    response_model=FeasibilityOut,
    summary="Would this MissionSpec be accepted? The violated conditions, or the warnings",
    responses={422: ERROR_RESPONSES[422]},
)
def feasibility(
    principal: Viewer,
    spec: Annotated[
        dict[str, Any], Body(openapi_examples={"ring": {"summary": "two-UAV ring", "value": SPEC_EXAMPLE}})
    ],
) -> FeasibilityOut:
    try:
        parsed = MissionSpec.model_validate(spec)
    except ValidationError as e:
        errors = [{"loc": loc, "msg": msg} for loc, msg in field_errors(e)]
        return FeasibilityOut(feasible=False, errors=errors, warnings=[])
    report = parsed.feasibility()
    figures = {k: float(v) for k, v in report.figures.items() if math.isfinite(float(v))}
    return FeasibilityOut(
        feasible=True,
        errors=[],
        warnings=list(report.warnings),
        figures=figures,
        slot_order=slot_ids(parsed),
        spacing_deg=math.degrees(parsed.spacing_rad),
        predicted_convergence=predicted_convergence(parsed),
    )
