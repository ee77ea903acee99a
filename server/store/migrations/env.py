"""Alembic environment for the Skyring store (run by :mod:`server.store.migrate`).

The target metadata is :data:`server.store.models.Base.metadata`. Online, the connection
comes from ``config.attributes["connection"]`` (what :func:`server.store.migrate.upgrade`
passes, an engine from :func:`server.store.db.make_engine`), or an engine is made from
``config.attributes["url"]``; offline (``--sql``) the URL is used to pick the dialect.
``render_as_batch`` lets later migrations alter tables on SQLite.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import Connection

from server.store.db import make_engine, normalize_url
from server.store.models import Base

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = config.attributes.get("url") or config.get_main_option("sqlalchemy.url")
    if not url:
        raise RuntimeError("no database: pass a connection or a URL in the Alembic config attributes")
    return str(url)


def _run(connection: Connection) -> None:
    context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_offline() -> None:
    context.configure(
        url=normalize_url(_url()),
        target_metadata=target_metadata,
        literal_binds=True,
        dialect_opts={"paramstyle": "named"},
        render_as_batch=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = make_engine(_url())
    try:
        with engine.connect() as conn:
            _run(conn)
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
