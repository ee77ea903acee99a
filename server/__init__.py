"""Skyring ground station (DESIGN §1, §5, §6).

:mod:`server.store` — SQLAlchemy models, Alembic migrations, repository functions and the
batched telemetry writer; :mod:`server.bus.base` (with :mod:`server.bus.zenoh_bus` and
:mod:`server.bus.memory_bus`) — the one I/O seam to the agents; :mod:`server.fleet.registry` — link
states; :mod:`server.formation.manager` — mission lifecycle, assignment and re-planning;
:mod:`server.api.auth` — bearer tokens and roles; :mod:`server.api.routes` — the API's routers;
:mod:`server.hub.fanout` (with :mod:`server.hub.messages`, :mod:`server.hub.buffers` and the route
:mod:`server.api.routes.ws`) — the WebSocket fan-out to browsers.
``server`` imports :mod:`sim_core` and :mod:`protocol`, never :mod:`uav_agent`.
"""
