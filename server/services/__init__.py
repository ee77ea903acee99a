"""Application services: what the API calls, between the routes and the parts of the ground station (DESIGN §1, §5).

The routes (:mod:`server.api.routes`) call services only; a service owns the persistence and
the events of what it does, and answers with typed outcomes or refuses with typed errors
(:mod:`server.services.errors`, mapped to HTTP in one place: :mod:`server.api.errors`)::

    api/routes ──▶ services ──▶ formation (manager, on the manager thread) ──▶ bus ──▶ fleet
                      │    └──▶ store (missions, events, telemetry, tokens)
                      └──────▶ hub (events and metrics to WebSocket subscribers)

* :mod:`~server.services.missions` — :class:`MissionService`: create, read, start, abort,
  complete, join, delete;
* :mod:`~server.services.mission_data` — :class:`MissionData`: graph, telemetry, CSV, metrics, events;
* :mod:`~server.services.fleet` — :class:`FleetService`: the fleet snapshot, UAV reads, commands
  with a result per UAV;
* :mod:`~server.services.events` — :class:`EventLog` (storage and fan-out) and the event JSON;
* :mod:`~server.services.live` — :class:`LiveMetrics`: the running missions' monitors;
* :mod:`~server.services.tokens` — :class:`TokenService`: API tokens;
* :mod:`~server.services.jobs` — :class:`ManagerJobs`: operations on the manager thread.

:func:`build_services` wires them over the parts :class:`server.station.Station` opened.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine

from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.persist import MissionPersister
from server.live.targets import TargetTracks
from server.services.events import EventLog
from server.services.fleet import FleetService
from server.services.jobs import ManagerJobs, Submit
from server.services.live import LiveMetrics
from server.services.mission_data import MissionData
from server.services.missions import MissionService
from server.services.tokens import Revoker, TokenService

__all__ = ["Services", "build_services"]


@dataclass(frozen=True)
class Services:
    """Every service of one running ground station."""

    events: EventLog
    jobs: ManagerJobs
    fleet: FleetService
    missions: MissionService
    data: MissionData
    live: LiveMetrics
    tokens: TokenService


def build_services(
    *,
    engine: Engine,
    manager: FormationManager,
    registry: FleetRegistry,
    persister: MissionPersister,
    events: EventLog,
    submit: Submit,
    revoker: Revoker,
    separation_horizontal_m: float,
    separation_vertical_m: float,
    publish_metrics: Callable[[str, Mapping[str, Any]], None] | None = None,
    targets: TargetTracks | None = None,
    live_uavs_per_tick: int = 500,
) -> Services:
    """The services over these parts. ``events`` is the manager's ``on_event`` sink already;
    ``submit`` runs a function on the manager thread; ``revoker`` revokes API tokens (the Authenticator)."""
    jobs = ManagerJobs(submit, manager=manager, persister=persister, events=events)
    fleet = FleetService(registry, engine, jobs)
    missions = MissionService(engine, jobs, links=fleet.links)
    live = LiveMetrics(
        manager,
        registry,
        separation_horizontal_m=separation_horizontal_m,
        separation_vertical_m=separation_vertical_m,
        publish=publish_metrics,
        targets=targets,
        uavs_per_tick=live_uavs_per_tick,
    )
    data = MissionData(engine, missions, events, live=live.of)
    return Services(events, jobs, fleet, missions, data, live, TokenService(engine, revoker))
