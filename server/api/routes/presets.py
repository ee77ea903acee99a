"""``GET /api/v1/presets`` and ``GET /api/v1/presets/{name}``: the shipped mission specifications (issue 14).

Every route calls :mod:`server.services.presets`. A preset's ``spec`` is a MissionSpec (DESIGN §3)
that ``POST /api/v1/missions`` accepts as it is.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, Field

from server.api.auth import Viewer
from server.api.errors import ERROR_RESPONSES
from server.services import presets as svc

__all__ = ["PresetOut", "PresetsOut", "router"]

router = APIRouter(
    prefix="/api/v1/presets", tags=["presets"], responses={401: ERROR_RESPONSES[401], 404: ERROR_RESPONSES[404]}
)


class PresetOut(BaseModel):
    """A shipped preset: its name, its recommended run length and its MissionSpec."""

    name: str = Field(examples=["paper-4uav-ring"])
    duration_s: float = Field(description="recommended run length (mission s)", examples=[1000.0])
    spec: dict[str, Any] = Field(description="a MissionSpec (DESIGN §3)")


class PresetsOut(BaseModel):
    presets: list[PresetOut]
    count: int


@router.get("", response_model=PresetsOut, summary="The shipped mission presets")
def list_presets(principal: Viewer) -> PresetsOut:
    items = [PresetOut(name=p.name, duration_s=p.duration_s, spec=p.spec) for p in svc.presets()]
    return PresetsOut(presets=items, count=len(items))


@router.get("/{name}", response_model=PresetOut, summary="One preset's MissionSpec")
def get_preset(principal: Viewer, name: str) -> PresetOut:
    p = svc.preset(name)
    return PresetOut(name=p.name, duration_s=p.duration_s, spec=p.spec)
