"""``/api/v1/missions``: create, list, start, abort, complete, delete, join, release preview (DESIGN §5).

Every route calls the :class:`~server.services.missions.MissionService` and turns its typed
outcome into the response; its refusals become API errors in one place (:mod:`server.api.errors`).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Query, Response, status

from protocol.mission import MissionSpec
from server.api.auth import Operator, Viewer
from server.api.deps import MissionsDep
from server.api.errors import ERROR_RESPONSES
from server.api.schemas import JoinBody, MissionList, MissionOut, MissionUavOut, OperationOut, StartBody
from server.api.schemas_preview import ReleasePreviewBody, ReleasePreviewOut
from server.services.events import EmittedEventOut
from server.services.missions import MissionView, Operation
from server.store import repo

__all__ = ["MAX_OFFSET", "mission_out", "operation_out", "router"]

MAX_OFFSET = 1_000_000_000
"""Largest ``offset`` a listing accepts (beyond any real store; a 64-bit overflow otherwise)."""

router = APIRouter(prefix="/api/v1/missions", tags=["missions"], responses={401: ERROR_RESPONSES[401]})

SPEC_EXAMPLE: dict[str, Any] = {
    "name": "paper-4uav",
    "architecture": "ring",
    "standoff_radius_m": 300.0,
    "nominal_airspeed_mps": 20.0,
    "airspeed_delta_max_mps": 5.0,
    "airspeed_min_mps": 10.0,
    "airspeed_max_mps": 30.0,
    "turn_rate_max_radps": 0.3,
    "heading_gain_per_s": 0.5,
    "target": {"position_m": [0, 0], "velocity_mps": [0, 0]},
    "wind_mps": [0, 0],
    "uavs": [
        {"id": "uav-1", "position_m": [500, 500], "heading_rad": 0.0, "altitude_m": 120.0},
        {"id": "uav-2", "position_m": [-500, 500], "heading_rad": 0.0, "altitude_m": 160.0},
    ],
    "ordering": "ccw",
}


def mission_out(view: MissionView) -> MissionOut:
    """The API view of a stored mission, with each UAV's link state."""
    rec = view.record
    return MissionOut(
        id=rec.id,
        name=rec.name,
        state=rec.state,
        architecture=rec.architecture,
        ordering=rec.ordering,
        target_id=rec.target_id,
        t0_ns=rec.t0_ns,
        time_scale=rec.time_scale,
        created_at=rec.created_at,
        updated_at=rec.updated_at,
        version=rec.version,
        spec=rec.spec,
        uavs=[
            MissionUavOut(
                uav_id=u.uav_id,
                slot=u.slot,
                neighbour_ids=list(u.neighbour_ids),
                spacing_rad=u.spacing_rad,
                spacing_deg=math.degrees(u.spacing_rad),
                gap_prev_rad=u.gap_prev_rad,
                gap_next_rad=u.gap_next_rad,
                active=u.active,
                link=view.links.get(u.uav_id),
            )
            for u in view.uavs
        ],
    )


def operation_out(op: Operation) -> OperationOut:
    """The API view of an operation: the mission after it, a result per UAV commanded, the events."""
    return OperationOut(
        mission=mission_out(op.mission),
        results={u: res.as_detail() | {"uav_id": u} for u, res in op.results.items()},
        events=[EmittedEventOut.of(e) for e in op.events],
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=MissionOut,
    summary="Create a draft mission from a MissionSpec",
    responses={403: ERROR_RESPONSES[403], 422: ERROR_RESPONSES[422]},
)
async def create_mission(
    missions: MissionsDep,
    principal: Operator,
    spec: Annotated[MissionSpec, Body(openapi_examples={"ring": {"summary": "two-UAV ring", "value": SPEC_EXAMPLE}})],
    target_id: Annotated[str, Query(min_length=1, max_length=63, description="id of the target track")] = "target-1",
) -> MissionOut:
    return mission_out(await missions.create(spec, target_id=target_id))


@router.get("", response_model=MissionList, summary="List missions (oldest first)")
def list_missions(
    missions: MissionsDep,
    principal: Viewer,
    state: Annotated[
        Literal["draft", "assigned", "running", "completed", "aborted"] | None, Query(description="only this state")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=repo.MAX_PAGE)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> MissionList:
    out = [mission_out(v) for v in missions.page(state=state, limit=limit, offset=offset)]
    return MissionList(missions=out, count=len(out))


@router.get("/{mission_id}", response_model=MissionOut, summary="One mission", responses={404: ERROR_RESPONSES[404]})
def get_mission(missions: MissionsDep, principal: Viewer, mission_id: str) -> MissionOut:
    return mission_out(missions.get(mission_id))


_OPERATION_ERRORS: dict[int | str, dict[str, Any]] = {s: ERROR_RESPONSES[s] for s in (403, 404, 409)}


@router.post(
    "/{mission_id}/start",
    response_model=OperationOut,
    summary="Assign every UAV its slot and start the mission clock",
    responses=_OPERATION_ERRORS,
)
async def start_mission(
    missions: MissionsDep, principal: Operator, mission_id: str, body: Annotated[StartBody | None, Body()] = None
) -> OperationOut:
    b = body or StartBody()
    return operation_out(await missions.start(mission_id, time_scale=b.time_scale, lead_s=b.lead_s))


@router.post(
    "/{mission_id}/abort",
    response_model=OperationOut,
    summary="Abort a mission: every UAV of its formation is told to abort",
    responses=_OPERATION_ERRORS,
)
async def abort_mission(missions: MissionsDep, principal: Operator, mission_id: str) -> OperationOut:
    return operation_out(await missions.abort(mission_id, reason=principal.name))


@router.post(
    "/{mission_id}/complete",
    response_model=OperationOut,
    summary="Complete a running mission: every UAV is released",
    responses=_OPERATION_ERRORS,
)
async def complete_mission(missions: MissionsDep, principal: Operator, mission_id: str) -> OperationOut:
    return operation_out(await missions.complete(mission_id))


@router.post(
    "/{mission_id}/uavs",
    response_model=OperationOut,
    summary="Add a UAV to a draft or running mission (placed by its current bearing)",
    responses=_OPERATION_ERRORS,
)
async def join_mission(missions: MissionsDep, principal: Operator, mission_id: str, body: JoinBody) -> OperationOut:
    return operation_out(await missions.join(mission_id, body.uav_id))


@router.post(
    "/{mission_id}/release-preview",
    response_model=ReleasePreviewOut,
    summary="What-if: the formation a running mission would fly without these UAVs (nothing is changed or sent)",
    responses={404: ERROR_RESPONSES[404], 409: ERROR_RESPONSES[409], 422: ERROR_RESPONSES[422]},
)
async def preview_release(
    missions: MissionsDep, principal: Viewer, mission_id: str, body: ReleasePreviewBody
) -> ReleasePreviewOut:
    return ReleasePreviewOut(**await missions.release_preview(mission_id, body.uav_ids))


@router.delete(
    "/{mission_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    summary="Delete a mission that is not running (its telemetry and events stay)",
    responses=_OPERATION_ERRORS,
)
async def delete_mission(missions: MissionsDep, principal: Operator, mission_id: str) -> Response:
    await missions.delete(mission_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
