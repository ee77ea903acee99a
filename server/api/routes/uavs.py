"""``/api/v1/uavs``: the fleet (link state active / stale / lost, last seen, mission) and commands (DESIGN §5).

Every route calls the :class:`~server.services.fleet.FleetService`.
"""

from __future__ import annotations

from fastapi import APIRouter, Request

from server.api.audit import note
from server.api.auth import Operator, Viewer
from server.api.deps import FleetDep
from server.api.errors import ERROR_RESPONSES
from server.api.schemas import CommandBody, CommandResultOut, UavList, UavOut

__all__ = ["router"]

router = APIRouter(prefix="/api/v1/uavs", tags=["uavs"], responses={401: ERROR_RESPONSES[401]})


@router.get("", response_model=UavList, summary="Every UAV heard: link state, last seen, mission")
def list_uavs(fleet: FleetDep, principal: Viewer) -> UavList:
    items = [UavOut(**u) for u in fleet.all()]
    return UavList(uavs=items, count=len(items))


@router.get("/{uav_id}", response_model=UavOut, summary="One UAV", responses={404: ERROR_RESPONSES[404]})
def get_uav(fleet: FleetDep, principal: Viewer, uav_id: str) -> UavOut:
    return UavOut(**fleet.get(uav_id))


@router.post(
    "/{uav_id}/commands",
    response_model=CommandResultOut,
    summary="Send a command (hold, resume, return, release) to one UAV; audited",
    responses={
        403: ERROR_RESPONSES[403],
        404: ERROR_RESPONSES[404],
        409: ERROR_RESPONSES[409],
        504: {"model": ERROR_RESPONSES[409]["model"], "description": "no reply from the UAV"},
    },
)
async def command_uav(
    fleet: FleetDep, principal: Operator, uav_id: str, body: CommandBody, request: Request
) -> CommandResultOut:
    note(request, op=body.op)
    result = await fleet.command_one(uav_id, body.op, actor=principal.name)
    return CommandResultOut(**result.as_detail(), uav_id=uav_id)
