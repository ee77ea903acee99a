"""FastAPI dependencies shared by the routers: the running :class:`~server.station.Station`, error mapping."""

from __future__ import annotations

from typing import Annotated, NoReturn

from fastapi import Depends, Request

from protocol import validate_id
from server.api.errors import ApiError
from server.formation.manager import JoinError
from server.formation.mission import MissionNotFound, MissionStateError
from server.formation.worker import WorkerStopped
from server.station import Station
from server.store import MissionNotFound as StoredMissionNotFound

__all__ = ["StationDep", "checked_id", "get_station", "raise_api_error"]


def get_station(request: Request) -> Station:
    """The station the lifespan opened (503 while it is not up)."""
    station = getattr(request.app.state, "station", None)
    if station is None:
        raise ApiError(503, "the ground station is starting", "unavailable")
    assert isinstance(station, Station)
    return station


StationDep = Annotated[Station, Depends(get_station)]


def checked_id(value: str, what: str) -> str:
    """``value`` if it follows the id rule (docs/wire.md §1), else a 404 naming the rule (it cannot exist)."""
    try:
        return validate_id(value, what=what)
    except ValueError as e:
        raise ApiError(404, f"no {what.removesuffix(' id')} {value!r}: {e}", "not_found") from None


def raise_api_error(exc: Exception) -> NoReturn:
    """Map a domain exception from the manager or the store to its API error (else re-raise)."""
    if isinstance(exc, MissionNotFound | StoredMissionNotFound):
        raise ApiError(404, str(exc), "not_found") from exc
    if isinstance(exc, MissionStateError):
        raise ApiError(409, str(exc), "invalid_state") from exc
    if isinstance(exc, JoinError):
        raise ApiError(409, str(exc), "join_refused") from exc
    if isinstance(exc, WorkerStopped):
        raise ApiError(503, str(exc), "unavailable") from exc
    if isinstance(exc, ValueError):
        raise ApiError(422, str(exc).splitlines()[0] if str(exc) else type(exc).__name__, "invalid_value") from exc
    raise exc
