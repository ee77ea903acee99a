"""The app factory (DESIGN §5): ``create_app(settings)`` → a FastAPI app whose lifespan runs the ground station.

Settings are built here (or passed in), never at import time. The lifespan starts a
:class:`~server.station.Station` (store migrations, Zenoh, writer, manager, recovery) in a worker
thread, then its asyncio side (the live fan-out); it first puts the secret-redacting filter on every
log handler (:mod:`server.logredact`); on shutdown it closes WebSocket clients,
then stops every part in reverse order. The routers are one per resource under ``/api/v1``;
``/healthz``, ``/readyz`` and ``/metrics`` are also at the root. The operator console (``web/``) is
served at ``/`` (server.api.console).
"""

from __future__ import annotations

import asyncio
import importlib.metadata
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI

from server import logredact
from server.api.audit import AnonymousAuditLimit, AuditMiddleware
from server.api.auth import route_refusal
from server.api.console import mount_console
from server.api.errors import ErrorBody, install_error_handlers
from server.api.gate import GateMiddleware
from server.api.routes.audit import router as audit_router
from server.api.routes.feasibility import router as feasibility_router
from server.api.routes.health import router as health_router
from server.api.routes.mission_data import router as mission_data_router
from server.api.routes.missions import router as missions_router
from server.api.routes.presets import router as presets_router
from server.api.routes.session import router as session_router
from server.api.routes.tokens import router as tokens_router
from server.api.routes.uavs import router as uavs_router
from server.api.routes.ws import router as ws_router
from server.early import EarlyStart
from server.settings import Settings, load_settings
from server.station import Station

__all__ = ["create_app", "server_version"]

DESCRIPTION = """\
The Skyring ground station: missions for cooperative standoff tracking (Lyapunov guidance
vector fields, chain and ring information architectures), the fleet's link states, stored
telemetry, events and alerts, and a live WebSocket feed at `/api/v1/ws`.

Authenticate with `Authorization: Bearer <token>`. Roles: **viewer** reads and subscribes;
**operator** also creates, starts, aborts and commands; **admin** also manages tokens.
Every error has the body `{"detail": "...", "code": "..."}`.
"""


def server_version() -> str:
    """The installed distribution's version."""
    try:
        return importlib.metadata.version("skyring")
    except importlib.metadata.PackageNotFoundError:
        return "0.0.0+unknown"


def create_app(
    settings: Settings | None = None, *, web_dir: Path | None = None, early: EarlyStart | None = None
) -> FastAPI:
    """A ground-station app for ``settings`` (default: from the environment, validated now); ``early``:
    the bus credentials and held storage worker ``skyring serve`` started already (:mod:`server.early`)."""
    cfg = settings if settings is not None else load_settings()
    version = server_version()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        logredact.install()  # uvicorn has set its handlers up by now: no token in any log line
        station = Station(cfg, version=version, early=early)
        try:
            await asyncio.to_thread(station.start)
        except BaseException:
            await asyncio.to_thread(station.stop)
            raise
        app.state.station = station
        await station.start_background()
        try:
            yield
        finally:
            await station.stop_background()
            await asyncio.to_thread(station.stop)
            app.state.station = None

    app = FastAPI(
        title="Skyring ground station",
        version=version,
        description=DESCRIPTION,
        lifespan=lifespan,
        openapi_tags=[
            {"name": "missions", "description": "mission lifecycle: draft → assigned → running → completed | aborted"},
            {"name": "mission data", "description": "graph, telemetry, metrics and events of a mission"},
            {"name": "uavs", "description": "the fleet and its commands"},
            {"name": "feasibility", "description": "validate a MissionSpec without creating it"},
            {"name": "presets", "description": "the mission specifications shipped with the server"},
            {"name": "session", "description": "who the caller is; one-use tickets for the WebSocket"},
            {"name": "tokens", "description": "API tokens (admin)"},
            {"name": "audit", "description": "the audit trail of every write (admin)"},
            {"name": "health", "description": "liveness, readiness, Prometheus metrics"},
        ],
    )
    app.state.station = None
    app.state.settings = cfg
    install_error_handlers(app, refusal=route_refusal)  # 401/403 before a body's 422
    app.add_middleware(GateMiddleware)  # inside the audit: the caller is judged before any body is read
    app.state.audit_limit = AnonymousAuditLimit()  # counted in /metrics
    app.add_middleware(AuditMiddleware, limit=app.state.audit_limit)
    for router in (
        missions_router,
        mission_data_router,
        uavs_router,
        feasibility_router,
        presets_router,
        session_router,
        tokens_router,
        audit_router,
        health_router,
        ws_router,
    ):
        app.include_router(router)
    _one_error_shape_in_openapi(app)
    mount_console(app, web_dir if web_dir is not None else cfg.web_dir)
    return app


def _one_error_shape_in_openapi(app: FastAPI) -> None:
    """Document every 422 with the body it really has (ErrorBody), not FastAPI's default
    ``HTTPValidationError``: validation errors go through the one error shape (server.api.errors)."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        ref = "#/components/schemas/ErrorBody"
        for ops in schema.get("paths", {}).values():
            for op in ops.values():
                r422 = op.get("responses", {}).get("422")
                if r422 is not None and "HTTPValidationError" in str(r422):
                    op["responses"]["422"] = {
                        "description": "invalid body or parameter",
                        "content": {"application/json": {"schema": {"$ref": ref}}},
                    }
        components = schema.get("components", {}).get("schemas", {})
        if "ErrorBody" not in components:
            components["ErrorBody"] = ErrorBody.model_json_schema()
        for name in ("HTTPValidationError", "ValidationError"):
            components.pop(name, None)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
