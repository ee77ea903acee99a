"""TelemetryWriter's outage logic against a fake store that fails on command (logic only: no
database): backoff, the bound, catch-up in full batches, idempotent retries of a cut-off COMMIT,
and the error classification behind them (server.store.outage, server.store.db.is_unavailable)."""

from __future__ import annotations

import random
import sqlite3
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, cast

import psycopg
import psycopg.errors
import pytest
from sqlalchemy import Connection, Engine
from sqlalchemy.exc import IntegrityError, OperationalError

from protocol.messages import UavState
from server.store.db import is_unavailable
from server.store.outage import PROBE_COLUMNS, Backoff, probe_of
from server.store.telemetry import TELEMETRY_COLUMNS
from server.store.writer import TelemetryWriter
from tests.waiting import wait_until

_KEY = [TELEMETRY_COLUMNS.index(c) for c in PROBE_COLUMNS]
_SEQ = TELEMETRY_COLUMNS.index("seq")


def _lost_connection() -> OperationalError:
    return OperationalError("COMMIT", None, psycopg.OperationalError("server closed the connection unexpectedly"))


def _sqlite_error(name: str, message: str) -> sqlite3.OperationalError:
    e = sqlite3.OperationalError(message)
    e.sqlite_errorname = name
    return e


class FakeStore:
    """A fake engine over an in-memory telemetry table. Each transaction takes the next step of
    :attr:`plan` ("ok" when it is empty): "down" fails to connect, "locked" fails on a lock,
    "commit_lost" fails at COMMIT without storing, "commit_cut" stores and then fails at COMMIT
    (the outcome the client cannot know). While :attr:`down_until` (monotonic s) is ahead, every
    transaction fails to connect."""

    def __init__(self) -> None:
        self.rows: list[tuple[Any, ...]] = []
        self.plan: deque[str] = deque()
        self.down_until = 0.0
        self.commits: list[int] = []  # rows of each transaction that stored rows
        self.attempt_times: list[float] = []
        self.lock = threading.Lock()

    def execution_options(self, **_options: Any) -> FakeStore:
        return self

    @contextmanager
    def begin(self) -> Iterator[list[tuple[Any, ...]]]:
        with self.lock:
            self.attempt_times.append(time.monotonic())
            step = self.plan.popleft() if self.plan else "ok"
            if time.monotonic() < self.down_until:
                step = "down"
        if step == "down":
            raise OperationalError("SELECT 1", None, psycopg.OperationalError("connection refused"))
        if step == "locked":
            raise OperationalError("BEGIN IMMEDIATE", None, _sqlite_error("SQLITE_BUSY", "database is locked"))
        pending: list[tuple[Any, ...]] = []
        yield pending
        if step == "commit_lost":
            raise _lost_connection()
        with self.lock:
            self.rows.extend(pending)
            if pending:
                self.commits.append(len(pending))
        if step == "commit_cut":
            raise _lost_connection()

    def seqs(self) -> list[int]:
        with self.lock:
            return [r[_SEQ] for r in self.rows]


class FakeWriter(TelemetryWriter):
    """The writer with its two statements (probe count, insert) run against a :class:`FakeStore`."""

    def count_rows(self, conn: Connection, key: tuple[Any, ...]) -> int:
        store = cast(FakeStore, self._engine)
        with store.lock:
            return sum(1 for r in store.rows if tuple(r[i] for i in _KEY) == key)

    def write_rows(self, conn: Connection, rows: Sequence[tuple[Any, ...]]) -> None:
        cast(list[tuple[Any, ...]], conn).extend(rows)


def _writer(store: FakeStore, **kwargs: Any) -> FakeWriter:
    options: dict[str, Any] = {"max_delay_s": 0.01, "retry_backoff_s": 0.002, "retry_backoff_max_s": 0.02}
    options.update(kwargs)
    return FakeWriter(cast(Engine, store), rng=random.Random(7), **options)


def _state(seq: int, uav: str = "uav-1") -> UavState:
    return UavState(uav_id=uav, seq=seq, t_s=seq * 0.1, stamp_ns=1_765_000_000_000_000_000 + seq, x_m=1.0,
                    y_m=2.0, z_m=3.0, heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0,
                    vy_mps=0.0, mode="tracking", mission_id="m-1")  # fmt: skip


# --- backoff -----------------------------------------------------------------------------------


def test_backoff_doubles_from_first_to_the_cap_with_jitter_in_the_upper_half() -> None:
    backoff = Backoff(0.1, 2.0, random.Random(1))
    ceilings, delays = [], []
    for _ in range(8):
        ceilings.append(backoff.ceiling_s())
        delays.append(backoff.next_s())
    assert ceilings == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.6, 2.0, 2.0, 2.0])
    assert all(c / 2 <= d <= c for c, d in zip(ceilings, delays, strict=True))
    assert len(set(delays)) == len(delays)  # jittered, not a fixed ladder
    backoff.reset()
    assert backoff.ceiling_s() == pytest.approx(0.1) and backoff.attempts == 0
    for _ in range(2000):  # the exponent saturates: never an overflow, never above the cap
        assert backoff.next_s() <= 2.0


@pytest.mark.parametrize(("first_s", "max_s"), [(-0.1, 1.0), (0.5, 0.1)])
def test_backoff_refuses_an_inverted_or_negative_range(first_s: float, max_s: float) -> None:
    with pytest.raises(ValueError, match="0 <= first_s <= max_s"):
        Backoff(first_s, max_s)


# --- classification ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("exc", "unavailable"),
    [
        (OperationalError("x", None, ValueError("gone"), connection_invalidated=True), True),
        (OperationalError("x", None, psycopg.OperationalError("connection refused")), True),
        (psycopg.OperationalError("consuming input failed: server closed the connection unexpectedly"), True),
        (psycopg.InterfaceError("the connection is closed"), True),
        (psycopg.errors.AdminShutdown("terminating connection due to administrator command"), True),
        (psycopg.errors.CrashShutdown("terminating connection because of crash of another process"), True),
        (psycopg.errors.CannotConnectNow("the database system is starting up"), True),
        (psycopg.errors.ConnectionFailure("connection failure"), True),
        (psycopg.errors.TooManyConnections("too many clients"), True),
        (OperationalError("x", None, psycopg.errors.LockNotAvailable("lock timeout")), False),
        (psycopg.errors.QueryCanceled("statement timeout"), False),
        (IntegrityError("x", None, psycopg.errors.UniqueViolation("duplicate key")), False),
        (OperationalError("x", None, _sqlite_error("SQLITE_CANTOPEN", "unable to open database file")), True),
        (OperationalError("x", None, _sqlite_error("SQLITE_IOERR_WRITE", "disk I/O error")), True),
        (OperationalError("x", None, _sqlite_error("SQLITE_FULL", "database or disk is full")), True),
        (OperationalError("x", None, _sqlite_error("SQLITE_BUSY", "database is locked")), False),
        (ValueError("not a database error"), False),
    ],
)
def test_is_unavailable_tells_an_unreachable_store_from_a_failed_statement(
    exc: BaseException, unavailable: bool
) -> None:
    assert is_unavailable(exc) is unavailable


def test_the_probe_is_the_last_rows_identity_and_arrival() -> None:
    # TELEMETRY_COLUMNS order: mission_id, uav_id, seq, t_s, stamp_ns, received_ns, then the rest
    rows = [(None, "a", 1, 0.1, 5, 9, *range(15)), ("m-1", "a", 2, 0.2, 6, 8, *range(15))]
    assert probe_of(rows) == ("m-1", 0.2, "a", 2, 6, 8)  # PROBE_COLUMNS order: the index's first
    with pytest.raises(ValueError, match="empty batch"):
        probe_of([])


# --- the writer through an outage --------------------------------------------------------------


def test_a_batch_is_retried_with_growing_pauses_until_the_store_is_back() -> None:
    store = FakeStore()
    store.down_until = time.monotonic() + 0.4
    with _writer(store, retry_backoff_s=0.01, retry_backoff_max_s=0.08) as writer:
        for seq in range(30):
            assert writer.offer(_state(seq), mission_id="m-1")
        assert wait_until(lambda: writer.stats()["store_unavailable"] == 1, 5.0)
        assert writer.flush(timeout=10)
        stats = writer.stats()
    assert store.seqs() == list(range(30))
    assert stats["written"] == 30 and stats["dropped"] == 0 and stats["dropped_write_failed"] == 0
    assert stats["outages"] == 1 and stats["store_unavailable"] == 0
    failures = int(stats["write_errors"])
    assert failures == len(store.attempt_times) - stats["batches"]
    # from the first failed attempt to the one that went through, which came after the store's return
    first, through = store.attempt_times[0], store.attempt_times[failures]
    assert through >= store.down_until
    assert stats["outage_s"] == pytest.approx(through - first, abs=0.05) and 0 <= stats["catch_up_s"] < 3.0
    gaps = [b - a for a, b in zip(store.attempt_times, store.attempt_times[1:], strict=False)]
    failed_gaps = gaps[:failures]
    # 0.01 doubling to 0.08, each in the upper half of its ceiling (sleep overshoots, never undershoots)
    ceilings = [min(0.08, 0.01 * 2**n) for n in range(len(failed_gaps))]
    assert all(g >= c / 2 for g, c in zip(failed_gaps, ceilings, strict=True)), (failed_gaps, ceilings)
    assert max(failed_gaps) < 0.08 + 0.5
    assert failures < 20  # backed off: a tight loop would have made thousands of attempts


def test_beyond_the_bound_the_excess_is_counted_and_all_that_was_accepted_is_stored() -> None:
    store = FakeStore()
    store.down_until = float("inf")
    with _writer(store, maxsize=20, batch_size=5) as writer:
        assert writer.offer(_state(0), mission_id="m-1")
        assert wait_until(lambda: writer.stats()["store_unavailable"] == 1, 5.0)  # seq 0 is in flight
        results = [writer.offer(_state(seq), mission_id="m-1") for seq in range(1, 101)]
        stats = writer.stats()
        assert results == [True] * 20 + [False] * 80  # the queue's bound, then refused
        assert stats["queue_depth"] == stats["max_queue_depth"] == 20
        assert stats["dropped_queue_full"] == stats["dropped"] == 80 and stats["dropped_write_failed"] == 0
        assert writer.close(timeout=0.2) is False  # closing does not give up on what it holds
        store.down_until = 0.0
        assert writer.close(timeout=10)
        stats = writer.stats()
    assert store.seqs() == list(range(21))
    assert stats["written"] == stats["accepted"] == 21 and stats["dropped"] == 80
    assert store.commits == [1, 5, 5, 5, 5]  # the stuck batch, then the backlog in full batches


def test_the_backlog_is_caught_up_in_full_batches_and_timed() -> None:
    store = FakeStore()
    with _writer(store, batch_size=100, max_delay_s=0.05) as writer:
        store.down_until = float("inf")
        assert writer.offer(_state(0), mission_id="m-1")
        assert wait_until(lambda: writer.stats()["store_unavailable"] == 1, 5.0)
        assert writer.offer_many([_state(seq) for seq in range(1, 451)]) == 450
        store.down_until = 0.0
        assert writer.flush(timeout=10)
        stats = writer.stats()
    assert store.commits == [1, 100, 100, 100, 100, 50]
    assert store.seqs() == list(range(451))
    assert stats["max_queue_depth"] == 450 and stats["outages"] == 1
    assert 0 < stats["catch_up_s"] < 5.0  # five batches after the store's return
    assert stats["max_lag_s"] >= stats["outage_s"] * 0.9  # the stuck sample waited out the outage


@pytest.mark.parametrize(
    ("plan", "recovered"),
    [
        (["commit_cut"], 1),  # stored, but the writer was told it failed: not stored again
        (["commit_lost"], 0),  # not stored: stored by the retry
        (["commit_lost", "down", "commit_cut", "down", "commit_lost"], 1),
        (["commit_cut", "commit_cut"], 1),  # the second attempt finds it and inserts nothing
    ],
)
def test_a_cut_off_commit_is_retried_without_duplicates_or_loss(plan: list[str], recovered: int) -> None:
    store = FakeStore()
    store.plan.extend(plan)
    with _writer(store, batch_size=50) as writer:
        writer.offer_many([_state(seq) for seq in range(50)], received_ns=1_000)
        assert writer.flush(timeout=10)
        for seq in range(50, 60):
            writer.offer(_state(seq), mission_id="m-1")
        assert writer.flush(timeout=10)
        stats = writer.stats()
    assert store.seqs() == list(range(60))
    assert stats["written"] == 60 and stats["dropped"] == 0
    assert stats["commits_recovered"] == recovered and stats["outages"] == 1


@pytest.mark.parametrize("step", ["commit_cut", "commit_lost"])
def test_the_probe_tells_wire_duplicates_of_the_last_sample_from_a_committed_batch(step: str) -> None:
    """The last sample of a batch is also stored, with the very same key (one arrival split across
    two batches), by the batch before it, and once more from another arrival: the probe count seen
    before inserting is what a retry compares with, so neither copy is mistaken for the other."""
    store = FakeStore()
    with _writer(store, batch_size=10) as writer:
        writer.offer(_state(9), mission_id="m-1", received_ns=500)  # another arrival of seq 9
        assert writer.flush(timeout=10)
        store.plan.extend(["ok", step])  # the second batch of the next call is cut off
        calls = [_state(9), *(_state(seq) for seq in range(9)), _state(9)]  # 10 + 1: two batches
        assert writer.offer_many(calls, received_ns=1_000) == 11
        assert writer.flush(timeout=10)
        stats = writer.stats()
    assert store.commits == [1, 10, 1]
    assert store.seqs() == [9, 9, *range(9), 9]
    assert stats["written"] == 12 and stats["commits_recovered"] == (step == "commit_cut")


def test_a_lock_is_not_an_outage_and_keeps_the_retry_once_rule() -> None:
    store = FakeStore()
    store.plan.extend(["locked", "ok", "locked", "locked"])
    with _writer(store, batch_size=5) as writer:
        writer.offer_many([_state(seq) for seq in range(5)])
        assert writer.flush(timeout=10)
        writer.offer_many([_state(seq) for seq in range(5, 10)])
        assert writer.flush(timeout=10)
        stats = writer.stats()
    assert store.seqs() == list(range(5))  # the second batch failed twice: dropped, as before
    assert stats["dropped_write_failed"] == 5 and stats["write_errors"] == 3
    assert stats["outages"] == 0 and stats["store_unavailable"] == 0 and stats["outage_s"] == 0.0
