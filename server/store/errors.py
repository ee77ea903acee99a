"""Exceptions raised by the store.

::

    StoreError                      base of everything raised on purpose by server.store
    ├── NotFound (LookupError)      a row the caller named does not exist
    │   └── MissionNotFound
    ├── AlreadyExists               a unique id is taken
    │   └── MissionExists
    ├── VersionConflict             optimistic concurrency: the row changed since it was read
    └── LastAdmin                   revoking this token would leave no active admin token

Database failures (connection lost, lock timeout, ...) are not wrapped: they surface as
:class:`sqlalchemy.exc.SQLAlchemyError`. Bad arguments (an id that breaks the id rule, an
unknown state) raise :class:`ValueError`.
"""

from __future__ import annotations

__all__ = [
    "AlreadyExists",
    "LastAdmin",
    "MissionExists",
    "MissionNotFound",
    "NotFound",
    "StoreError",
    "VersionConflict",
]


class StoreError(Exception):
    """Base class of the store's own exceptions."""


class NotFound(StoreError, LookupError):
    """The row the caller named does not exist."""


class MissionNotFound(NotFound):
    """No mission with this id: in the store, among the formation manager's missions, or asked of a
    service (the one class: :mod:`server.services.errors` re-exports it). ``reason``, when given,
    says why the id cannot name one (it breaks the id rule)."""

    def __init__(self, mission_id: str, *, reason: str = "") -> None:
        super().__init__(f"no mission {mission_id!r}: {reason}" if reason else f"no mission {mission_id!r}")
        self.mission_id = mission_id


class AlreadyExists(StoreError):
    """A unique id is already taken."""


class MissionExists(AlreadyExists):
    """A mission with this id already exists."""

    def __init__(self, mission_id: str) -> None:
        super().__init__(f"mission {mission_id!r} already exists")
        self.mission_id = mission_id


class VersionConflict(StoreError):
    """The row's ``version`` is not the one the caller expected (someone else changed it)."""

    def __init__(self, what: str, *, expected: int, actual: int) -> None:
        super().__init__(f"{what} is at version {actual}, not the expected {expected}")
        self.expected = expected
        self.actual = actual


class LastAdmin(StoreError):
    """Revoking this token would leave the store without an active admin token."""

    def __init__(self, token_id: str) -> None:
        super().__init__(f"token {token_id!r} is the last active admin token; create another admin first")
        self.token_id = token_id
