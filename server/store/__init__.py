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

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names, for type checkers; at run time each is imported when first used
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

_HOMES: dict[str, str] = {
    "repo": "server.store.repo",
    "make_engine": "server.store.db",
    "normalize_url": "server.store.db",
    "session_factory": "server.store.db",
    "writes": "server.store.db",
    "AlreadyExists": "server.store.errors",
    "MissionExists": "server.store.errors",
    "MissionNotFound": "server.store.errors",
    "NotFound": "server.store.errors",
    "StoreError": "server.store.errors",
    "VersionConflict": "server.store.errors",
    "alembic_config": "server.store.migrate",
    "current_revision": "server.store.migrate",
    "head_revision": "server.store.migrate",
    "upgrade": "server.store.migrate",
    "API_ROLES": "server.store.models",
    "MISSION_STATES": "server.store.models",
    "ApiRole": "server.store.models",
    "Base": "server.store.models",
    "MissionState": "server.store.models",
    "EventRecord": "server.store.records",
    "MissionRecord": "server.store.records",
    "MissionUavRecord": "server.store.records",
    "NewToken": "server.store.records",
    "SeqCoverage": "server.store.records",
    "TelemetrySample": "server.store.records",
    "TokenRecord": "server.store.records",
    "UavRecord": "server.store.records",
    "UavSeen": "server.store.records",
    "TelemetryWriter": "server.store.writer",
}
"""Where each exported name lives. The package imports nothing itself (PEP 562): the storage
worker imports the writer and the engine without the repository and alembic (start-up, issue 16
target 6), and ``from server.store import X`` imports X's module on first use."""


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(home)
    value = module if home == f"{__name__}.{name}" else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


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
