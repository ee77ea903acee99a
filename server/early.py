"""What ``skyring serve`` starts before it imports the station (issue 16 target 6, start-up).

The storage worker needs about a second of imports of its own (SQLAlchemy, the protocol's models)
before it stores anything, and ``/readyz`` waits for it. Spawned by the station's start, after the
station's own second of imports, it was the last check to pass (docs/capacity.md, "Start-up"). So
``skyring serve`` resolves the bus credentials and spawns the worker *held*
(:func:`server.ingest.source.spawn_ingest`) as soon as its settings are valid, and the two
interpreters import side by side on the machine's cores; the station takes both over
(:meth:`EarlyStart.take`) and releases the worker once the store is migrated and its router
listens. Importing this module costs little beyond the settings: it is imported before FastAPI.
"""

from __future__ import annotations

import threading

from protocol import Keys
from server.bus.credentials import BusAuth, resolve_bus_auth
from server.ingest.source import RelayedIngest, spawn_ingest
from server.settings import Settings

__all__ = ["EarlyStart", "start_early"]


class EarlyStart:
    """The bus credentials and the held storage worker, until the station takes them (module docstring)."""

    def __init__(self, bus_auth: BusAuth, ingest: RelayedIngest | None) -> None:
        self._bus_auth: BusAuth | None = bus_auth
        self._ingest = ingest
        self._lock = threading.Lock()

    def take(self) -> tuple[BusAuth, RelayedIngest | None] | None:
        """Hand both over to the station, which then owns them; None once taken or closed."""
        with self._lock:
            if self._bus_auth is None:
                return None
            taken = (self._bus_auth, self._ingest)
            self._bus_auth, self._ingest = None, None
        return taken

    def close(self) -> None:
        """Stop the held worker and remove per-run credentials, unless the station took them (idempotent)."""
        taken = self.take()
        if taken is None:
            return
        bus_auth, ingest = taken
        if ingest is not None:
            ingest.close()  # held, it exits by itself having opened nothing
        bus_auth.close()


def start_early(settings: Settings) -> EarlyStart:
    """Resolve the bus credentials and spawn the storage worker held (module docstring).

    Raises ValueError as :func:`~server.bus.credentials.resolve_bus_auth` does."""
    bus_auth = resolve_bus_auth(settings)
    try:
        ingest = spawn_ingest(settings, Keys(settings.key_prefix), bus_auth=bus_auth)
    except BaseException:
        bus_auth.close()
        raise
    return EarlyStart(bus_auth, ingest)
