"""A mission's data: ``graph``, ``telemetry`` (decimated), ``telemetry.csv``, ``metrics``, ``events`` (DESIGN §5)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from protocol import UavState
from protocol.mission import slot_ids as spec_slot_ids
from server.api.auth import Viewer
from server.api.deps import StationDep
from server.api.errors import ERROR_RESPONSES, ApiError
from server.api.routes.missions import MAX_OFFSET, stored_mission
from server.api.schemas import EventOut, EventsOut, GraphOut, MissionMetricsOut, TelemetryOut
from server.station import event_json
from server.store import repo
from sim_core.formation import graph_of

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
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(repo.TELEMETRY_COLUMNS)
    row = repo.telemetry_values(state, received_ns=state.stamp_ns + 4_000_000, mission_id=state.mission_id)
    out.writerow(["" if v is None else v for v in row])
    return buf.getvalue()


CSV_EXAMPLE = _csv_example()


def _window(since_s: float | None, until_s: float | None) -> None:
    if since_s is not None and until_s is not None and since_s > until_s:
        raise ApiError(422, f"since_s ({since_s}) is after until_s ({until_s})", "invalid_parameter")


@router.get("/{mission_id}/graph", response_model=GraphOut, summary="The information architecture as a graph")
def get_graph(station: StationDep, principal: Viewer, mission_id: str) -> GraphOut:
    rec, uavs = stored_mission(station, mission_id)
    # not started: the formation the spec would give
    slot_ids = [u.uav_id for u in sorted(uavs, key=lambda u: u.slot)] if uavs else spec_slot_ids(rec.mission_spec())
    g: dict[str, Any] = graph_of("ring" if rec.architecture == "ring" else "chain", slot_ids).as_dict()
    return GraphOut(mission_id=rec.id, architecture=rec.architecture, ordering=rec.ordering, slot_ids=slot_ids, **g)


@router.get(
    "/{mission_id}/telemetry",
    response_model=TelemetryOut,
    summary="Stored samples, decimated per UAV to at most max_points",
)
def get_telemetry(
    station: StationDep,
    principal: Viewer,
    mission_id: str,
    uav_id: Annotated[str | None, Query(min_length=1, max_length=63)] = None,
    since_s: FiniteS = None,
    until_s: FiniteS = None,
    max_points: Annotated[int, Query(ge=2, le=MAX_POINTS_LIMIT, description="per UAV")] = 2000,
) -> TelemetryOut:
    stored_mission(station, mission_id)
    _window(since_s, until_s)
    with station.engine.connect() as conn:
        rows = repo.telemetry_rows(conn, mission_id, uav_id, since_s, until_s, max_points)
    samples = [{name: getattr(r, name) for name in repo.TELEMETRY_COLUMNS} for r in rows]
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
    station: StationDep,
    principal: Viewer,
    mission_id: str,
    uav_id: Annotated[str | None, Query(min_length=1, max_length=63)] = None,
    since_s: FiniteS = None,
    until_s: FiniteS = None,
) -> StreamingResponse:
    stored_mission(station, mission_id)
    _window(since_s, until_s)

    def rows() -> Iterator[str]:
        buf = io.StringIO()
        out = csv.writer(buf, lineterminator="\n")
        out.writerow(repo.TELEMETRY_COLUMNS)
        with station.engine.connect() as conn:
            for i, row in enumerate(repo.iter_telemetry(conn, mission_id, uav_id, since_s, until_s), 1):
                out.writerow(["" if v is None else v for v in row])
                if i % 2000 == 0:
                    yield buf.getvalue()
                    buf.seek(0)
                    buf.truncate()
        yield buf.getvalue()

    return StreamingResponse(
        rows(),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{mission_id}-telemetry.csv"'},
    )


@router.get(
    "/{mission_id}/metrics",
    response_model=MissionMetricsOut,
    summary="Live mission metrics (running missions) and stored sample counts",
)
def get_metrics(station: StationDep, principal: Viewer, mission_id: str) -> dict[str, Any]:
    rec, uavs = stored_mission(station, mission_id)
    with station.engine.connect() as conn:
        stored = repo.telemetry_count_by_uav(conn, mission_id)
    live = station.mission_metrics.get(mission_id)
    out: dict[str, Any] = {
        "mission_id": rec.id,
        "state": rec.state,
        "live": live is not None,
        "stored_samples": stored,
        "stored_samples_total": sum(stored.values()),
        "n_uavs": sum(1 for u in uavs if u.active),
        "spacing_deg": math.degrees(uavs[0].spacing_rad) if uavs else None,
    }
    if live is not None:
        out.update({k: v for k, v in live.items() if k not in out})
    return out


@router.get("/{mission_id}/events", response_model=EventsOut, summary="The mission's events, oldest first")
def get_events(
    station: StationDep,
    principal: Viewer,
    mission_id: str,
    type_prefix: Annotated[str | None, Query(alias="type", max_length=64, description="only types starting so")] = None,
    limit: Annotated[int, Query(ge=1, le=repo.MAX_PAGE)] = 1000,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> EventsOut:
    stored_mission(station, mission_id)
    with station.engine.connect() as conn:
        records = repo.list_events(conn, mission_id, limit=limit, offset=offset, type_prefix=type_prefix)
    events = [EventOut(**event_json(r)) for r in records]
    return EventsOut(mission_id=mission_id, events=events, count=len(events))
