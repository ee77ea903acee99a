"""Skyring ground station (DESIGN §1, §5, §6).

Subpackages: :mod:`server.store` (SQLAlchemy models, Alembic migrations, repository
functions and the batched telemetry writer). ``server`` imports :mod:`sim_core` and
:mod:`protocol`, never :mod:`uav_agent`.
"""
