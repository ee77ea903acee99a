"""How the telemetry writer rides out a database outage (:mod:`server.store.writer`, DESIGN §6).

- :class:`Backoff`: the pause before each retry of a batch while the store is unreachable,
  capped exponential with jitter: attempt *n* (from 0) waits a uniform draw in
  ``[d/2, d]`` with ``d = min(max_s, first_s * 2**n)`` (0.1 s doubling to 2 s by default).
- The idempotency probe: telemetry has no unique key (duplicates received on the wire are
  stored and counted), so a batch whose COMMIT was cut off — it may or may not have been
  committed — cannot simply be inserted again, nor rely on ``ON CONFLICT``. Instead every
  attempt, inside its own transaction and before inserting, counts the stored rows that match
  the batch's last row on :data:`PROBE_COLUMNS` (:func:`count_like`; the telemetry index
  serves it, ~0.1 ms in the database). A transaction is atomic, so after a failed attempt the
  next one counts again: a count above the one the failed attempt saw means its COMMIT went
  through and the batch is done; the same count means nothing of it was stored and it is
  inserted (again). Nothing else inserts a row with that key meanwhile: ``received_ns`` is this
  writer's clock reading when the sample arrived, so rows of other batches, even wire
  duplicates of the same sample, do not match. The same SQL works on SQLite and PostgreSQL.
- :data:`OUTAGE_COUNTERS` and :data:`OUTAGE_GAUGES`: the writer's outage figures, named as in
  :meth:`TelemetryWriter.stats`, with the help text ``/metrics`` shows.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from typing import Any, Final, cast

from sqlalchemy import Connection, Table, func, select

from server.store.models import Telemetry
from server.store.sql import eq_or_null
from server.store.telemetry import TELEMETRY_COLUMNS

__all__ = [
    "DEFAULT_RETRY_BACKOFF_MAX_S",
    "DEFAULT_RETRY_BACKOFF_S",
    "OUTAGE_COUNTERS",
    "OUTAGE_GAUGES",
    "PROBE_COLUMNS",
    "Backoff",
    "count_like",
    "probe_of",
]

DEFAULT_RETRY_BACKOFF_S: Final = 0.1
"""First pause before retrying a failed batch (s)."""
DEFAULT_RETRY_BACKOFF_MAX_S: Final = 0.5
"""Longest pause between two attempts while the store is unreachable (s). Short: every second the
writer waits past the store's return is a second more of backlog in its bounded queue (10 000
samples at 1000 UAVs × 10 Hz; with 2 s the 1000-UAV soak's 5 s PostgreSQL restart filled the
100 000-sample queue, docs/operations.md "Soak"), and an attempt on a store that is down costs one
refused connection."""

PROBE_COLUMNS: Final = ("mission_id", "t_s", "uav_id", "seq", "stamp_ns", "received_ns")
"""The columns a batch's probe row is matched on: the telemetry index's three, then the sample's
identity and its arrival time at the ground station."""
_PROBE_INDEX: Final = tuple(TELEMETRY_COLUMNS.index(c) for c in PROBE_COLUMNS)
_telemetry = cast(Table, Telemetry.__table__)

OUTAGE_COUNTERS: Final = {
    "dropped_queue_full": "telemetry samples refused because the writer's queue was full (beyond its bound)",
    "dropped_write_failed": "telemetry samples dropped after their batch failed twice (not for an outage)",
    "outages": "times the store became unreachable for the telemetry writer",
    "commits_recovered": "telemetry batches whose cut-off COMMIT had succeeded (found stored, not re-inserted)",
}
"""Monotonic writer counters beyond those ``/metrics`` always had: name in ``stats()`` → help."""
OUTAGE_GAUGES: Final = {
    "max_queue_depth": ("max_queue_depth", "most telemetry samples waiting for the writer at once"),
    "store_unavailable": ("store_unavailable", "1 while the telemetry writer cannot reach the store"),
    "outage_s": ("outage_seconds", "length of the current or last store outage"),
    "catch_up_s": ("catch_up_seconds", "time from the store's return until the backlog of its last outage was stored"),
}
"""Writer gauges: name in ``stats()`` → (``skyring_telemetry_`` metric suffix, help)."""


class Backoff:
    """Pauses between attempts: capped exponential with jitter (module docstring).

    ``first_s`` is the first delay's upper end and ``max_s`` the cap (s, ``0 <= first_s <=
    max_s``); ``rng`` draws the jitter (a seeded :class:`random.Random` makes it repeatable)."""

    def __init__(self, first_s: float, max_s: float, rng: random.Random | None = None) -> None:
        if not 0 <= first_s <= max_s:
            raise ValueError(f"backoff needs 0 <= first_s <= max_s, got first_s={first_s}, max_s={max_s}")
        self.first_s = first_s
        self.max_s = max_s
        self.attempts = 0
        self._rng = rng if rng is not None else random.Random()

    def ceiling_s(self) -> float:
        """The upper end of the next delay, ``min(max_s, first_s * 2**attempts)`` (s)."""
        return min(self.max_s, self.first_s * 2.0 ** min(self.attempts, 64))

    def next_s(self) -> float:
        """The next delay (s), uniform in ``[ceiling/2, ceiling]``; advances the exponent."""
        ceiling = self.ceiling_s()
        self.attempts += 1
        return self._rng.uniform(ceiling / 2, ceiling)

    def reset(self) -> None:
        """Start again from ``first_s`` (after a success)."""
        self.attempts = 0


def probe_of(rows: Sequence[tuple[Any, ...]]) -> tuple[Any, ...]:
    """The probe key of a non-empty batch of :data:`~server.store.telemetry.TELEMETRY_COLUMNS`
    tuples: its last row's :data:`PROBE_COLUMNS`."""
    if not rows:
        raise ValueError("an empty batch has no probe row")
    return tuple(rows[-1][i] for i in _PROBE_INDEX)


def count_like(conn: Connection, key: tuple[Any, ...]) -> int:
    """Stored telemetry rows equal to ``key`` on :data:`PROBE_COLUMNS` (NULL matching NULL),
    as the transaction of ``conn`` sees them."""
    t = _telemetry
    where = [eq_or_null(t.c[name], value) for name, value in zip(PROBE_COLUMNS, key, strict=True)]
    return int(conn.execute(select(func.count()).select_from(t).where(*where)).scalar_one())
