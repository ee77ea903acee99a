"""A mission's data: ``graph``, ``telemetry`` (decimated), ``telemetry.csv``, ``telemetry/frames``
(aligned replay frames), ``telemetry/span``, ``metrics``, ``events`` (DESIGN §5).

Every route calls :class:`~server.services.mission_data.MissionData`.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from protocol import UavState
from server.api.auth import Viewer
from server.api.deps import DataDep
from server.api.errors import ERROR_RESPONSES
from server.api.routes.missions import MAX_OFFSET
from server.api.schemas import EventsOut, GraphOut, MissionMetricsOut, TelemetryOut
from server.api.schemas_frames import TelemetryFramesOut, TelemetrySpanOut
from server.services.events import EventFilter
from server.services.mission_data import csv_text
from server.store import repo

__all__ = ["router"]

router = APIRouter(
    prefix="/api/v1/missions",
    tags=["mission data"],
    responses={401: ERROR_RESPONSES[401], 404: ERROR_RESPONSES[404], 422: ERROR_RESPONSES[422]},
)

MAX_POINTS_LIMIT = 100_000
FiniteS = Annotated[float | None, Query(allow_inf_nan=False, ge=-1e12, le=1e12, description="mission seconds")]


def _csv_example() -> str:
    """The export's header and one row, written the way the export writes them (OpenAPI example)."""
    state = UavState(
        uav_id="uav-1", seq=1201, t_s=120.1, stamp_ns=1_765_700_000_000_000_000, x_m=291.4, y_m=-72.6, z_m=120.0,
        heading_rad=1.82, airspeed_mps=21.3, turn_rate_radps=0.067, vx_mps=-5.2, vy_mps=20.6, mode="tracking",
        mission_id="m-3f2a", slot=0, range_m=300.3, bearing_rad=-0.244,
    )  # fmt: skip
    row = repo.telemetry_values(state, received_ns=state.stamp_ns + 4_000_000, mission_id=state.mission_id)
    return csv_text([repo.TELEMETRY_COLUMNS, row])


CSV_EXAMPLE = _csv_example()


@router.get("/{mission_id}/graph", response_model=GraphOut, summary="The information architecture as a graph")
def get_graph(data: DataDep, principal: Viewer, mission_id: str) -> GraphOut:
    g = data.graph(mission_id)
    rec = g.mission.record
    return GraphOut(
        mission_id=rec.id, architecture=rec.architecture, ordering=rec.ordering, slot_ids=g.slot_ids, **g.graph
    )


@router.get(
    "/{mission_id}/telemetry",
    response_model=TelemetryOut,
    summary="Stored samples, decimated per UAV to at most max_points",
)
def get_telemetry(
    data: DataDep,
    principal: Viewer,
    mission_id: str,
    uav_id: Annotated[str | None, Query(min_length=1, max_length=63)] = None,
    since_s: FiniteS = None,
    until_s: FiniteS = None,
    max_points: Annotated[int, Query(ge=2, le=MAX_POINTS_LIMIT, description="per UAV")] = 2000,
) -> TelemetryOut:
    samples = data.telemetry(mission_id, uav_id, since_s, until_s, max_points)
    return TelemetryOut(mission_id=mission_id, count=len(samples), max_points=max_points, samples=samples)


@router.get(
    "/{mission_id}/telemetry.csv",
    summary="Every stored sample as CSV (streamed)",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {"example": CSV_EXAMPLE}}, "description": "one row per sample, header first"}
    },
)
def get_telemetry_csv(
    data: DataDep,
    principal: Viewer,
    mission_id: str,
    uav_id: Annotated[str | None, Query(min_length=1, max_length=63)] = None,
    since_s: FiniteS = None,
    until_s: FiniteS = None,
) -> StreamingResponse:
    chunks = data.telemetry_csv(mission_id, uav_id, since_s, until_s)
    return StreamingResponse(
        chunks,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{mission_id}-telemetry.csv"'},
    )


@router.get(
    "/{mission_id}/telemetry/span",
    response_model=TelemetrySpanOut,
    summary="The stored time span of a mission's telemetry (first and last t_s, samples, UAVs)",
)
def get_telemetry_span(data: DataDep, principal: Viewer, mission_id: str) -> dict[str, Any]:
    return data.span(mission_id)


@router.get(
    "/{mission_id}/telemetry/frames",
    response_model=TelemetryFramesOut,
    summary="Aligned replay frames every step_s, columnar and byte-bounded (next_since_s pages on)",
)
def get_telemetry_frames(
    data: DataDep,
    principal: Viewer,
    mission_id: str,
    since_s: FiniteS = None,
    until_s: FiniteS = None,
    step_s: Annotated[
        float, Query(allow_inf_nan=False, ge=0.01, le=3600.0, description="seconds between frames")
    ] = 0.1,
) -> dict[str, Any]:
    return data.frames(mission_id, since_s, until_s, step_s)


@router.get(
    "/{mission_id}/metrics",
    response_model=MissionMetricsOut,
    summary="Live mission metrics (running missions) and stored sample counts",
)
def get_metrics(data: DataDep, principal: Viewer, mission_id: str) -> dict[str, Any]:
    return data.metrics(mission_id)


@router.get("/{mission_id}/events", response_model=EventsOut, summary="The mission's events, oldest first")
def get_events(
    data: DataDep,
    principal: Viewer,
    mission_id: str,
    type_prefix: Annotated[str | None, Query(alias="type", max_length=64, description="only types starting so")] = None,
    limit: Annotated[int, Query(ge=1, le=repo.MAX_PAGE)] = 1000,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
    after_id: Annotated[
        int | None, Query(ge=0, le=2**62, description="only events stored after this one (fills a gap)")
    ] = None,
    since_s: FiniteS = None,
    until_s: FiniteS = None,
) -> EventsOut:
    where = EventFilter(type_prefix=type_prefix, after_id=after_id, since_s=since_s, until_s=until_s)
    events = data.events(mission_id, where, limit=limit, offset=offset)
    return EventsOut(mission_id=mission_id, events=events, count=len(events))
