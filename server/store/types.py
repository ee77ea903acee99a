"""Portable column types shared by the models and the migrations.

- :class:`UtcDateTime`: a timezone-aware UTC :class:`datetime.datetime` on both SQLite (which has
  no time zones: stored as naive UTC text) and PostgreSQL (``timestamp with time zone``). Naive
  datetimes are refused on the way in, so local wall time can never slip into the store.
- :data:`BIGINT_PK`: a 64-bit auto-increment primary key. SQLite only auto-increments an
  ``INTEGER PRIMARY KEY`` (the rowid, already 64-bit), so the type is ``INTEGER`` there and
  ``BIGINT`` elsewhere.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Final

from sqlalchemy import BigInteger, DateTime, Dialect, Integer
from sqlalchemy.types import TypeDecorator, TypeEngine

__all__ = ["BIGINT_PK", "UtcDateTime", "utc_now"]

BIGINT_PK: Final[TypeEngine[int]] = BigInteger().with_variant(Integer(), "sqlite")


def utc_now() -> datetime:
    """The current wall-clock time as an aware UTC datetime."""
    return datetime.now(UTC)


class UtcDateTime(TypeDecorator[datetime]):
    """Aware UTC datetime column (``DateTime(timezone=True)`` underneath)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None or value.utcoffset() is None:
            raise ValueError(f"naive datetime {value.isoformat()} refused: pass an aware (UTC) datetime")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)
