"""What the repository modules share: where a function runs its statements, a NULL-aware
equality, the page limits and the argument checks (ValueError naming the argument)."""

from __future__ import annotations

from typing import Any, Final, TypeAlias, cast

from sqlalchemy import ColumnElement, Connection
from sqlalchemy.orm import Session

__all__ = [
    "MAX_PAGE",
    "Executor",
    "check_page",
    "check_stamp_ns",
    "dialect_name",
    "eq_or_null",
]

MAX_PAGE: Final = 10_000
"""Largest ``limit`` a listing accepts."""
_I64_MAX: Final = 2**63 - 1

Executor: TypeAlias = Session | Connection
"""Where a repository function runs its statements."""


def eq_or_null(column: Any, value: str | None) -> ColumnElement[bool]:
    """``column = value``, or ``column IS NULL`` for None (e.g. telemetry or events of no mission)."""
    return cast(ColumnElement[bool], column.is_(None) if value is None else column == value)


def dialect_name(conn: Executor) -> str:
    return conn.get_bind().dialect.name if isinstance(conn, Session) else conn.dialect.name


def check_page(limit: int, offset: int) -> None:
    if not 1 <= limit <= MAX_PAGE:
        raise ValueError(f"limit must be in 1..{MAX_PAGE}, got {limit}")
    if offset < 0:
        raise ValueError(f"offset must be >= 0, got {offset}")


def check_stamp_ns(value: int, what: str) -> int:
    if not 0 <= value <= _I64_MAX:
        raise ValueError(f"{what} must be in 0..2^63-1 (UNIX ns), got {value}")
    return value
