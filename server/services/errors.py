"""What a service refuses, as typed exceptions that also subclass the built-in they are (DESIGN §5).

A caller may catch the precise class or the built-in (``except ValueError`` still works).
Each message is the one sentence an operator reads (the API shows it as ``detail``)::

    ServiceError                         (marker base: every refusal of a service)
    ├── UavNotFound(LookupError)         no such UAV heard
    ├── TokenNotFound(LookupError)       no such API token, or it is revoked already
    ├── PresetNotFound(LookupError)      no shipped preset of that name
    ├── InvalidState(ValueError)         the mission's state does not allow it (MissionStateError)
    ├── JoinRefused(ValueError)          a UAV that cannot join, refused before any command
    ├── StartFailed(ValueError)          commands went out, no UAV started; .results per UAV
    ├── JoinFailed(ValueError)           commands went out, the UAV did not join; .results
    ├── CommandRefused(ValueError)       the UAV answered no; .result
    ├── CommandNoReply(TimeoutError)     the UAV did not answer (after retries); .result
    ├── LastAdminToken(ValueError)       the only active admin token cannot be revoked
    ├── InvalidParameter(ValueError)     a query that cannot be answered (a time window that ends before it starts)
    ├── InvalidValue(ValueError)         any other bad argument (a time scale out of range ...)
    └── Unavailable(RuntimeError)        the ground station is shutting down

    MissionNotFound(LookupError)         no such mission (or an id that breaks the id rule): the
                                         store's own class (server.store.errors), re-exported, not
                                         a ServiceError; the services, the manager and the store
                                         raise the same one, and the API's table maps it too

:func:`translated` turns what the manager, the worker and the store raise into these (the
services call it on every job); the API maps them to HTTP in one place (:mod:`server.api.errors`).
"""

from __future__ import annotations

from collections.abc import Mapping

from server.fleet.commands import UavResult
from server.formation.manager import JoinError
from server.formation.mission import MissionStateError
from server.formation.worker import WorkerStopped
from server.store.errors import LastAdmin, MissionNotFound

__all__ = [
    "CommandNoReply",
    "CommandRefused",
    "InvalidParameter",
    "InvalidState",
    "InvalidValue",
    "JoinFailed",
    "JoinRefused",
    "LastAdminToken",
    "MissionNotFound",
    "PresetNotFound",
    "ServiceError",
    "StartFailed",
    "TokenNotFound",
    "UavNotFound",
    "Unavailable",
    "translated",
]


class ServiceError(Exception):
    """Base of every refusal of a service (module docstring)."""


class UavNotFound(ServiceError, LookupError):
    """No UAV with that id has been heard (the message says since when)."""


class TokenNotFound(ServiceError, LookupError):
    """No API token with that id, or it is revoked already."""


class PresetNotFound(ServiceError, LookupError):
    """No shipped preset of that name."""


class InvalidState(ServiceError, ValueError):
    """The mission's state does not allow the operation; the message names the state."""


class JoinRefused(ServiceError, ValueError):
    """A UAV that cannot join a mission (unknown position, busy, already in it ...); no command went out."""


class _WithResults(ServiceError, ValueError):
    """An operation whose commands went out and did not do what was asked; ``results``: how each UAV answered."""

    def __init__(self, message: str, reason: str, results: Mapping[str, UavResult]) -> None:
        super().__init__(message)
        self.reason = reason
        self.results = dict(results)


class StartFailed(_WithResults):
    """No UAV acked its assignment, or none acked ``start``: the mission did not start."""

    def __init__(self, mission_id: str, reason: str, results: Mapping[str, UavResult]) -> None:
        super().__init__(f"mission {mission_id!r} did not start: {reason}", reason, results)
        self.mission_id = mission_id


class JoinFailed(_WithResults):
    """The UAV did not ack its assignment or its start: it did not join."""

    def __init__(self, mission_id: str, uav_id: str, reason: str, results: Mapping[str, UavResult]) -> None:
        super().__init__(f"{uav_id} did not join mission {mission_id!r}: {reason}", reason, results)
        self.mission_id, self.uav_id = mission_id, uav_id


class CommandRefused(ServiceError, ValueError):
    """The UAV refused the command; ``result`` holds its answer."""

    def __init__(self, result: UavResult) -> None:
        super().__init__(f"{result.uav_id} refused {result.op}: {result.reason}")
        self.result = result


class CommandNoReply(ServiceError, TimeoutError):
    """The UAV did not answer the command (every attempt timed out); ``result`` says how many."""

    def __init__(self, result: UavResult) -> None:
        super().__init__(f"{result.uav_id} did not answer {result.op}: {result.reason}")
        self.result = result


class LastAdminToken(ServiceError, ValueError):
    """Revoking this token would leave no active admin token."""


class InvalidParameter(ServiceError, ValueError):
    """A query parameter that cannot be answered as given; the message says which and why."""


class InvalidValue(ServiceError, ValueError):
    """A bad argument; the message is the first line of what rejected it."""


class Unavailable(ServiceError, RuntimeError):
    """The ground station is shutting down: the operation was not run."""


def _first_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def translated(exc: BaseException) -> BaseException:
    """The service error for an exception of the layers below (``exc`` itself when it is none of theirs)."""
    if isinstance(exc, ServiceError | MissionNotFound):
        return exc
    if isinstance(exc, MissionStateError):
        return InvalidState(str(exc))
    if isinstance(exc, JoinError):
        return JoinRefused(str(exc))
    if isinstance(exc, LastAdmin):
        return LastAdminToken(str(exc))
    if isinstance(exc, WorkerStopped):
        return Unavailable(str(exc))
    if isinstance(exc, ValueError):
        return InvalidValue(_first_line(exc))
    return exc
