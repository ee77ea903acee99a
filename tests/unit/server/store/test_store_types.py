"""server.store.types: aware-UTC datetimes on both backends."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone

import pytest
from sqlalchemy.dialects import postgresql, sqlite

from server.store.types import UtcDateTime, utc_now

CEST = timezone(timedelta(hours=2))


def test_naive_datetimes_are_refused() -> None:
    with pytest.raises(ValueError, match="naive datetime"):
        UtcDateTime().process_bind_param(datetime(2026, 1, 1, 12, 0), sqlite.dialect())


def test_bind_converts_to_utc() -> None:
    local = datetime(2026, 6, 1, 14, 30, tzinfo=CEST)
    assert UtcDateTime().process_bind_param(local, sqlite.dialect()) == datetime(2026, 6, 1, 12, 30)
    pg = UtcDateTime().process_bind_param(local, postgresql.dialect())
    assert pg == local and pg is not None and pg.tzinfo is UTC


def test_results_are_aware_utc() -> None:
    got = UtcDateTime().process_result_value(datetime(2026, 6, 1, 12, 30), sqlite.dialect())
    assert got == datetime(2026, 6, 1, 12, 30, tzinfo=UTC) and got is not None and got.tzinfo is UTC
    got = UtcDateTime().process_result_value(datetime(2026, 6, 1, 14, 30, tzinfo=CEST), postgresql.dialect())
    assert got is not None and got.tzinfo is UTC and got.hour == 12
    assert UtcDateTime().process_result_value(None, sqlite.dialect()) is None


def test_utc_now_is_aware() -> None:
    assert utc_now().tzinfo is UTC
