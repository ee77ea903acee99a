"""``/api/v1/missions``: create, list, start, abort, complete, delete, join (DESIGN §5).

Reads come from the store (the manager persists every change before an operation returns);
operations run as jobs on the manager thread (:meth:`server.station.Station.call`).
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Query, Response, status

from protocol.mission import MissionSpec
from server.api.auth import Operator, Viewer
from server.api.deps import StationDep, checked_id, raise_api_error
from server.api.errors import ERROR_RESPONSES, ApiError
from server.api.schemas import JoinBody, MissionList, MissionOut, MissionUavOut, OperationOut, StartBody
from server.formation.manager import OperationResult
from server.formation.mission import Mission
from server.station import Station
from server.store import MissionRecord, MissionUavRecord, repo

__all__ = ["MAX_OFFSET", "mission_out", "router", "stored_mission"]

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


def stored_mission(station: Station, mission_id: str) -> tuple[MissionRecord, list[MissionUavRecord]]:
    """The stored mission and its formation, or a 404."""
    checked_id(mission_id, "mission id")
    with station.engine.connect() as conn:
        rec = repo.get_mission(conn, mission_id)
        if rec is None:
            raise ApiError(404, f"no mission {mission_id!r}", "not_found")
        return rec, repo.list_mission_uavs(conn, mission_id)


def mission_out(station: Station, rec: MissionRecord, uavs: list[MissionUavRecord]) -> MissionOut:
    """The API view of a stored mission, with each UAV's link state from the fleet snapshot."""
    links = {u["uav_id"]: u["link"] for u in station.fleet}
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
                link=links.get(u.uav_id),
            )
            for u in uavs
        ],
    )


def _operation_out(station: Station, result: OperationResult, events: list[dict[str, Any]]) -> OperationOut:
    assert result.mission is not None
    rec, uavs = stored_mission(station, result.mission.id)
    all_results = dict(result.results)
    r = result.replan
    while r is not None:
        all_results.update(r.results)
        r = r.replan
    return OperationOut(
        mission=mission_out(station, rec, uavs),
        results={u: res.as_detail() | {"uav_id": u} for u, res in all_results.items()},
        events=events,
    )


def _events_json(result: OperationResult) -> list[dict[str, Any]]:
    return [
        {"type": e.type, "mission_id": e.mission_id, "detail": e.detail, "t_s": e.t_s, "stamp_ns": e.stamp_ns}
        for e in result.all_events()
    ]


def _refuse_on(events: list[dict[str, Any]], event_type: str, code: str, what: str) -> None:
    """A 409 ``code`` with the reason and the per-UAV results when the operation emitted ``event_type``."""
    failed = next((e for e in events if e["type"] == event_type), None)
    if failed is not None:
        detail = failed["detail"]
        raise ApiError(409, f"{what}: {detail.get('reason')}", code, extra={"results": detail.get("results", {})})


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=MissionOut,
    summary="Create a draft mission from a MissionSpec",
    responses={403: ERROR_RESPONSES[403], 422: ERROR_RESPONSES[422]},
)
async def create_mission(
    station: StationDep,
    principal: Operator,
    spec: Annotated[MissionSpec, Body(openapi_examples={"ring": {"summary": "two-UAV ring", "value": SPEC_EXAMPLE}})],
    target_id: Annotated[str, Query(min_length=1, max_length=63, description="id of the target track")] = "target-1",
) -> MissionOut:
    def job() -> Mission:
        m = station.manager.create(spec, target_id=target_id)
        try:
            station.persister.create(m)
        except Exception:
            station.manager.forget(m.id)
            raise
        return m

    try:
        m = await station.call(job)
    except Exception as e:
        raise_api_error(e)
    rec, uavs = stored_mission(station, m.id)
    return mission_out(station, rec, uavs)


@router.get("", response_model=MissionList, summary="List missions (oldest first)")
def list_missions(
    station: StationDep,
    principal: Viewer,
    state: Annotated[
        Literal["draft", "assigned", "running", "completed", "aborted"] | None, Query(description="only this state")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=repo.MAX_PAGE)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> MissionList:
    with station.engine.connect() as conn:
        records = repo.list_missions(conn, state=state, limit=limit, offset=offset)
        out = [mission_out(station, r, repo.list_mission_uavs(conn, r.id)) for r in records]
    return MissionList(missions=out, count=len(out))


@router.get("/{mission_id}", response_model=MissionOut, summary="One mission", responses={404: ERROR_RESPONSES[404]})
def get_mission(station: StationDep, principal: Viewer, mission_id: str) -> MissionOut:
    rec, uavs = stored_mission(station, mission_id)
    return mission_out(station, rec, uavs)


async def _operate(station: Station, mission_id: str, op: Any) -> OperationResult:
    stored_mission(station, mission_id)  # 404 before queueing anything
    try:
        result: OperationResult = await station.call(op)
    except Exception as e:
        raise_api_error(e)
    return result


@router.post(
    "/{mission_id}/start",
    response_model=OperationOut,
    summary="Assign every UAV its slot and start the mission clock",
    responses={403: ERROR_RESPONSES[403], 404: ERROR_RESPONSES[404], 409: ERROR_RESPONSES[409]},
)
async def start_mission(
    station: StationDep, principal: Operator, mission_id: str, body: Annotated[StartBody | None, Body()] = None
) -> OperationOut:
    b = body or StartBody()
    result = await _operate(
        station,
        mission_id,
        lambda: station.manager.start(mission_id, time.time_ns(), time_scale=b.time_scale, lead_s=b.lead_s),
    )
    events = _events_json(result)
    _refuse_on(events, "mission.start_failed", "start_failed", f"mission {mission_id!r} did not start")
    return _operation_out(station, result, events)


@router.post(
    "/{mission_id}/abort",
    response_model=OperationOut,
    summary="Abort a mission: every UAV of its formation is told to abort",
    responses={403: ERROR_RESPONSES[403], 404: ERROR_RESPONSES[404], 409: ERROR_RESPONSES[409]},
)
async def abort_mission(station: StationDep, principal: Operator, mission_id: str) -> OperationOut:
    result = await _operate(station, mission_id, lambda: station.manager.abort(mission_id, reason=principal.name))
    return _operation_out(station, result, _events_json(result))


@router.post(
    "/{mission_id}/complete",
    response_model=OperationOut,
    summary="Complete a running mission: every UAV is released",
    responses={403: ERROR_RESPONSES[403], 404: ERROR_RESPONSES[404], 409: ERROR_RESPONSES[409]},
)
async def complete_mission(station: StationDep, principal: Operator, mission_id: str) -> OperationOut:
    result = await _operate(station, mission_id, lambda: station.manager.complete(mission_id))
    return _operation_out(station, result, _events_json(result))


@router.post(
    "/{mission_id}/uavs",
    response_model=OperationOut,
    summary="Add a UAV to a draft or running mission (placed by its current bearing)",
    responses={403: ERROR_RESPONSES[403], 404: ERROR_RESPONSES[404], 409: ERROR_RESPONSES[409]},
)
async def join_mission(station: StationDep, principal: Operator, mission_id: str, body: JoinBody) -> OperationOut:
    result = await _operate(station, mission_id, lambda: station.manager.join(mission_id, body.uav_id))
    events = _events_json(result)
    _refuse_on(events, "uav.join_failed", "join_failed", f"{body.uav_id} did not join mission {mission_id!r}")
    return _operation_out(station, result, events)


@router.delete(
    "/{mission_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    summary="Delete a mission that is not running (its telemetry and events stay)",
    responses={403: ERROR_RESPONSES[403], 404: ERROR_RESPONSES[404], 409: ERROR_RESPONSES[409]},
)
async def delete_mission(station: StationDep, principal: Operator, mission_id: str) -> Response:
    stored_mission(station, mission_id)

    def job() -> None:
        if station.managed(mission_id) is not None:
            station.manager.forget(mission_id)  # MissionStateError while running or assigned
        station.persister.delete(mission_id)

    try:
        await station.call(job)
    except Exception as e:
        raise_api_error(e)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
