"""What the repository modules share: where a function runs its statements, and a NULL-aware equality."""

from __future__ import annotations

from typing import Any, TypeAlias, cast

from sqlalchemy import ColumnElement, Connection
from sqlalchemy.orm import Session

__all__ = ["Executor", "eq_or_null"]

Executor: TypeAlias = Session | Connection
"""Where a repository function runs its statements."""


def eq_or_null(column: Any, value: str | None) -> ColumnElement[bool]:
    """``column = value``, or ``column IS NULL`` for None (e.g. telemetry or events of no mission)."""
    return cast(ColumnElement[bool], column.is_(None) if value is None else column == value)
