"""Skyring ground station (DESIGN §1, §5, §6).

:mod:`server.store` — SQLAlchemy models, Alembic migrations, repository functions and the
batched telemetry writer; :mod:`server.bus` (with :mod:`server.zenoh_bus` and
:mod:`server.memory_bus`) — the one I/O seam to the agents; :mod:`server.fleet` — link
states; :mod:`server.formation` — mission lifecycle, assignment and re-planning;
:mod:`server.auth` — bearer tokens and roles; :mod:`server.routers` — the API's routers;
:mod:`server.hub` (with :mod:`server.ws_messages`, :mod:`server.hub_buffers` and the route
:mod:`server.routers.ws`) — the WebSocket fan-out to browsers.
``server`` imports :mod:`sim_core` and :mod:`protocol`, never :mod:`uav_agent`.
"""
