"""The ground station's store (DESIGN §6): SQLAlchemy 2 models, Alembic migrations, the
repository functions and the batched telemetry writer, on SQLite (default) or PostgreSQL.

Modules: :mod:`~server.store.models` (schema), :mod:`~server.store.db` (engines),
:mod:`~server.store.migrate` (``upgrade``/``current_revision``), :mod:`~server.store.repo`
(every query, re-exported from one module per resource: :mod:`~server.store.missions`,
:mod:`~server.store.uavs`, :mod:`~server.store.events`, :mod:`~server.store.api_tokens`,
:mod:`~server.store.telemetry`; records in :mod:`~server.store.records`; what they share in
:mod:`~server.store.sql`), :mod:`~server.store.writer`
(:class:`TelemetryWriter`), :mod:`~server.store.tokens` (API token format and hashing),
:mod:`~server.store.decimate` (the telemetry decimation rule), :mod:`~server.store.errors`,
:mod:`~server.store.scratch` (throwaway PostgreSQL databases for tests and benchmarks).

Typical use::

    from server.store import make_engine, repo, upgrade, TelemetryWriter

    upgrade(url)
    engine = make_engine(url)
    with engine.begin() as conn:
        mission = repo.create_mission(conn, spec)
    with TelemetryWriter(engine) as writer:
        writer.offer(state, mission_id=mission.id)
"""

from server.store import repo
from server.store.db import make_engine, normalize_url, session_factory, writes
from server.store.errors import (
    AlreadyExists,
    MissionExists,
    MissionNotFound,
    NotFound,
    StoreError,
    VersionConflict,
)
from server.store.migrate import alembic_config, current_revision, head_revision, upgrade
from server.store.models import API_ROLES, MISSION_STATES, ApiRole, Base, MissionState
from server.store.records import (
    EventRecord,
    MissionRecord,
    MissionUavRecord,
    NewToken,
    SeqCoverage,
    TelemetrySample,
    TokenRecord,
    UavRecord,
    UavSeen,
)
from server.store.writer import TelemetryWriter

__all__ = [
    "API_ROLES",
    "MISSION_STATES",
    "AlreadyExists",
    "ApiRole",
    "Base",
    "EventRecord",
    "MissionExists",
    "MissionNotFound",
    "MissionRecord",
    "MissionState",
    "MissionUavRecord",
    "NewToken",
    "NotFound",
    "SeqCoverage",
    "StoreError",
    "TelemetrySample",
    "TelemetryWriter",
    "TokenRecord",
    "UavRecord",
    "UavSeen",
    "VersionConflict",
    "alembic_config",
    "current_revision",
    "head_revision",
    "make_engine",
    "normalize_url",
    "repo",
    "session_factory",
    "upgrade",
    "writes",
]
