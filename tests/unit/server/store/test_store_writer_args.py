"""TelemetryWriter refuses settings that would make it unbounded or spin."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine

from server.store.db import make_engine
from server.store.writer import TelemetryWriter


@pytest.fixture
def engine(tmp_path: Path) -> Iterator[Engine]:
    e = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    yield e
    e.dispose()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"maxsize": 0}, "maxsize must be >= 1"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
        ({"max_delay_s": 0.0}, "max_delay_s must be > 0"),
        ({"retry_backoff_s": -1.0}, "retry_backoff_s must be >= 0"),
        ({"retry_backoff_s": 0.5, "retry_backoff_max_s": 0.1}, "retry_backoff_max_s must be >= retry_backoff_s"),
    ],
)
def test_bad_settings_are_refused(engine: Engine, kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TelemetryWriter(engine, **kwargs)  # type: ignore[arg-type]


def test_an_idle_writer_starts_and_stops(engine: Engine) -> None:
    writer = TelemetryWriter(engine, maxsize=5)
    assert writer.alive
    assert writer.flush(timeout=1)
    assert writer.close(timeout=2)
    assert not writer.alive
    assert writer.stats() == {
        "received": 0,
        "accepted": 0,
        "written": 0,
        "batches": 0,
        "dropped": 0,
        "dropped_queue_full": 0,
        "dropped_write_failed": 0,
        "dropped_closed": 0,
        "write_errors": 0,
        "last_batch_rows": 0,
        "last_batch_s": 0.0,
        "max_lag_s": 0.0,
        "queue_depth": 0,
        "queue_maxsize": 5,
        "max_queue_depth": 0,
        "outages": 0,
        "store_unavailable": 0,
        "outage_s": 0.0,
        "catch_up_s": 0.0,
        "commits_recovered": 0,
    }


def test_the_backoffs_cap_defaults_to_half_a_second_or_the_first_pause_if_longer(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'w.db'}")
    try:
        for first, cap in ((0.1, 0.5), (1.0, 1.0)):
            writer = TelemetryWriter(engine, retry_backoff_s=first)
            try:
                assert writer._retry_backoff_max_s == cap
            finally:
                writer.close(timeout=5.0)
    finally:
        engine.dispose()
