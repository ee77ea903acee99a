"""The station's bus credentials (docs/operations.md, bus security; DESIGN §4).

:func:`resolve_bus_auth` turns the settings into the files the station's session and its
storage worker open the bus with:

* ``SKYRING_ZENOH_AUTH=false``: none (a warning is logged: anyone reaching the router may
  publish states and command the agents).
* ``SKYRING_ZENOH_CREDENTIALS_FILE`` (0600): the station's own identity (a ``router`` identity
  when it embeds the router, else ``station``), ``SKYRING_ZENOH_ACL_FILE`` replacing its ACL and
  ``SKYRING_ZENOH_STORAGE_CREDENTIALS_FILE`` the worker's (default: the station's, without its ZID).
* Neither, with the embedded router: per-run credentials for the router and the storage worker,
  issued into a private temp folder removed by :meth:`BusAuth.close`; no one else can join until
  credentials are issued (``skyring bus-credentials``). Joining a router without a file is refused
  by the settings (:attr:`~server.settings.Settings.bus_credentials_problem`).
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

from protocol import Keys
from protocol.bus_auth import Identity, issue
from server.settings import Settings

__all__ = ["BusAuth", "resolve_bus_auth"]

log = logging.getLogger("skyring.server.bus")


@dataclass
class BusAuth:
    """Credentials files of the station's session and of its storage worker (None: unauthenticated)."""

    station: Path | None = None
    storage: Path | None = None
    acl: Path | None = None
    storage_own_zid: bool = True
    """False when the worker shares the station's file (two sessions may not share a ZID)."""
    _issued: tempfile.TemporaryDirectory[str] | None = None

    def close(self) -> None:
        """Remove per-run credentials (idempotent)."""
        if self._issued is not None:
            self._issued.cleanup()
            self._issued = None


def resolve_bus_auth(settings: Settings) -> BusAuth:
    """The station's :class:`BusAuth` (module docstring). Raises ValueError as the settings'
    :attr:`~server.settings.Settings.bus_credentials_problem`."""
    s = settings
    if not s.zenoh_auth:
        log.warning(
            "SKYRING_ZENOH_AUTH=false: the Zenoh bus is unauthenticated, anyone who reaches it can publish "
            "UAV states and command the agents (docs/operations.md, bus security)"
        )
        return BusAuth()
    problem = s.bus_credentials_problem
    if problem is not None:
        raise ValueError(problem)
    if s.zenoh_credentials_file is not None:
        storage = s.zenoh_storage_credentials_file
        return BusAuth(
            station=s.zenoh_credentials_file,
            storage=storage or s.zenoh_credentials_file,
            acl=s.zenoh_acl_file,
            storage_own_zid=storage is not None,
        )
    issued = tempfile.TemporaryDirectory(prefix="skyring-bus-")
    files = issue(
        Path(issued.name) / "bus",
        [Identity("router", "router"), Identity("storage", "storage")],
        keys=Keys(s.key_prefix),
    )
    log.warning(
        "no SKYRING_ZENOH_CREDENTIALS_FILE: the embedded router accepts only this station's storage worker; "
        "issue credentials for agent hosts with `skyring bus-credentials` (docs/operations.md, bus security)"
    )
    return BusAuth(station=files["router"], storage=files["storage"], _issued=issued)
