"""FastAPI dependencies shared by the routes: the running station's services (DESIGN §5).

Routes take the service they call as a dependency (``missions: MissionsDep``) and never reach
into the station's parts (:data:`StationDep`, the station itself, is for the health probes,
which report on those parts). Each alias answers 503 ``unavailable`` while the ground station is
starting. :data:`TokensDep` needs only the station's ``engine`` and ``auth`` (an app that
serves the token routes alone, as the auth tests build, has no other part), :data:`TicketsDep`
only its ``auth``.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request

from server.api.errors import ApiError
from server.services import Services
from server.services.events import EventLog
from server.services.fleet import FleetService
from server.services.mission_data import MissionData
from server.services.missions import MissionService
from server.services.tickets import TicketBook
from server.services.tokens import TokenService
from server.station import Station

__all__ = [
    "DataDep",
    "EventsDep",
    "FleetDep",
    "MissionsDep",
    "StationDep",
    "TicketsDep",
    "TokensDep",
    "get_services",
    "get_station",
]


def _station(request: Request) -> Any:
    station = getattr(request.app.state, "station", None)
    if station is None:
        raise ApiError(503, "the ground station is starting", "unavailable")
    return station


def get_station(request: Request) -> Station:
    """The station the lifespan opened (503 while it is not up)."""
    station = _station(request)
    assert isinstance(station, Station)
    return station


def get_services(request: Request) -> Services:
    """The services of the station the lifespan opened (503 while it is not up)."""
    services = getattr(_station(request), "services", None)
    if not isinstance(services, Services):
        raise ApiError(503, "the ground station is starting", "unavailable")
    return services


def _missions(request: Request) -> MissionService:
    return get_services(request).missions


def _data(request: Request) -> MissionData:
    return get_services(request).data


def _fleet(request: Request) -> FleetService:
    return get_services(request).fleet


def _events(request: Request) -> EventLog:
    return get_services(request).events


def _tokens(request: Request) -> TokenService:
    station = _station(request)
    services = getattr(station, "services", None)
    if isinstance(services, Services):
        return services.tokens
    return TokenService(station.engine, station.auth)


def _tickets(request: Request) -> TicketBook[Any]:
    book = getattr(getattr(_station(request), "auth", None), "tickets", None)
    if not isinstance(book, TicketBook):
        raise ApiError(503, "the ground station is starting", "unavailable")
    return book


StationDep = Annotated[Station, Depends(get_station)]
MissionsDep = Annotated[MissionService, Depends(_missions)]
DataDep = Annotated[MissionData, Depends(_data)]
FleetDep = Annotated[FleetService, Depends(_fleet)]
EventsDep = Annotated[EventLog, Depends(_events)]
TokensDep = Annotated[TokenService, Depends(_tokens)]
TicketsDep = Annotated[TicketBook[Any], Depends(_tickets)]
"""The one-use WebSocket tickets (held by the station's Authenticator: a revoked token's go with it)."""
