"""``/api/v1/uavs``: the fleet (link state active / stale / lost, last seen, mission) and commands (DESIGN §5)."""

from __future__ import annotations

import time
import uuid
from typing import Any

from fastapi import APIRouter, Request

from protocol import Command
from server.api.audit import note
from server.api.auth import Operator, Viewer
from server.api.deps import StationDep, checked_id, raise_api_error
from server.api.errors import ERROR_RESPONSES, ApiError
from server.api.schemas import CommandBody, CommandResultOut, UavList, UavOut
from server.ingest.states import state_sample
from server.station import Station
from server.store import UavRecord, repo

__all__ = ["router"]

router = APIRouter(prefix="/api/v1/uavs", tags=["uavs"], responses={401: ERROR_RESPONSES[401]})

_LEAVES_FORMATION = ("return", "release")


def _from_store(rec: UavRecord) -> dict[str, Any]:
    return {
        "uav_id": rec.id,
        "link": None,
        "reason": "not heard since the ground station started",
        "first_seen_ns": rec.first_seen_ns,
        "last_seen_ns": rec.last_seen_ns,
        "token": None,
        "samples": 0,
        "mode": rec.last_mode,
        "mission_id": rec.mission_id,
        "slot": None,
        "degraded": None,
        "missions": [],
        "last_state": None,
    }


def _served(item: dict[str, Any]) -> dict[str, Any]:
    """A fleet snapshot entry with its last state as JSON-ready data."""
    st = item.get("last_state")
    return {**item, "last_state": state_sample(st)} if st is not None and not isinstance(st, dict) else item


def _all(station: Station) -> list[dict[str, Any]]:
    live = {u["uav_id"]: _served(u) for u in station.fleet}
    with station.engine.connect() as conn:
        stored = repo.list_uavs(conn)
    out = dict(live)
    for rec in stored:
        out.setdefault(rec.id, _from_store(rec))
    return [out[k] for k in sorted(out)]


@router.get("", response_model=UavList, summary="Every UAV heard: link state, last seen, mission")
def list_uavs(station: StationDep, principal: Viewer) -> UavList:
    items = [UavOut(**u) for u in _all(station)]
    return UavList(uavs=items, count=len(items))


@router.get("/{uav_id}", response_model=UavOut, summary="One UAV", responses={404: ERROR_RESPONSES[404]})
def get_uav(station: StationDep, principal: Viewer, uav_id: str) -> UavOut:
    checked_id(uav_id, "uav id")
    live = station.uav_view(uav_id)
    if live is not None:
        return UavOut(**_served(live))
    with station.engine.connect() as conn:
        rec = repo.get_uav(conn, uav_id)
    if rec is None:
        raise ApiError(404, f"no uav {uav_id!r}: never heard", "not_found")
    return UavOut(**_from_store(rec))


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
    station: StationDep, principal: Operator, uav_id: str, body: CommandBody, request: Request
) -> CommandResultOut:
    note(request, op=body.op)
    checked_id(uav_id, "uav id")
    if station.uav_view(uav_id) is None:
        raise ApiError(404, f"no uav {uav_id!r}: not heard since the ground station started", "not_found")

    def job() -> tuple[Any, list[str]]:
        missions = station.manager.missions_of(uav_id)
        m = missions[0] if missions else None
        now = time.time_ns()
        cmd = Command(
            op=body.op,
            command_id=f"api.{body.op}.{uuid.uuid4().hex[:16]}",
            stamp_ns=now,
            t_s=m.mission_time_s(now) if m is not None else 0.0,
            mission_id=m.id if m is not None else None,
        )
        result = station.manager.sender.send(uav_id, cmd)
        replanned = []
        if result.ok and body.op in _LEAVES_FORMATION:
            for mission in missions:
                station.manager.remove(mission.id, uav_id, f"{body.op} commanded by {principal.name}")
                replanned.append(mission.id)
        return result, replanned

    try:
        result, _ = await station.call(job)
    except Exception as e:
        raise_api_error(e)
    out = CommandResultOut(**result.as_detail(), uav_id=uav_id)
    if result.outcome == "refused":
        raise ApiError(409, f"{uav_id} refused {body.op}: {result.reason}", "command_refused")
    if result.outcome == "no_reply":
        raise ApiError(504, f"{uav_id} did not answer {body.op}: {result.reason}", "no_reply")
    return out
