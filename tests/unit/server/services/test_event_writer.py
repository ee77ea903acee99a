"""The event log's writer thread (server.services.events.EventLog): the tick hands its events over
without waiting (``flush_later``), a job waits for its own (``flush``), batches are stored in the
order handed over, a refused batch is never overtaken, the bound holds, ``close`` stores what is left.
A real migrated SQLite store; the fan-out captured."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine, text

from protocol import GcsEvent
from server.services.events import EventLog
from server.store import make_engine, upgrade


def _ev(name: str) -> GcsEvent:
    return GcsEvent(type=f"test.{name}", mission_id="m-w", detail={"name": name}, stamp_ns=1_700_000_000_000_000_000,
                    t_s=0.0)  # fmt: skip


@pytest.fixture
def engine(tmp_path: Path) -> Iterator[Engine]:
    url = f"sqlite:///{tmp_path / 'events.db'}"
    upgrade(url)
    eng = make_engine(url)
    yield eng
    eng.dispose()


def _stored(engine: Engine) -> list[str]:
    with engine.connect() as conn:
        return [r[0] for r in conn.execute(text("SELECT type FROM events ORDER BY id"))]


class Gate:
    """A fan-out that can hold the writer (it runs on the writer thread, after the commit)."""

    def __init__(self) -> None:
        self.open = threading.Event()
        self.open.set()
        self.entered = threading.Event()
        self.seen: list[str] = []

    def __call__(self, mission_id: str, items: list[dict[str, Any]]) -> None:
        self.entered.set()
        assert self.open.wait(10.0)
        self.seen.extend(e["type"] for e in items)


def test_handed_over_batches_are_stored_in_order_while_the_caller_goes_on(engine: Engine) -> None:
    gate = Gate()
    log = EventLog(engine, publish=gate)
    gate.open.clear()
    log.queue(_ev("a"))
    log.flush_later()
    assert gate.entered.wait(10.0)  # the writer is held inside the first batch's fan-out
    for name in ("b", "c"):
        log.queue(_ev(name))
        log.flush_later()  # returns although the writer is held
    assert log.pending == 3  # b, c handed over, a in flight (committed, its fan-out held)
    log.queue(_ev("d"))
    gate.open.set()
    stored = log.flush()  # a job: waits for its own batch, after those before it
    assert [e.type for e in stored] == ["test.d"]
    assert _stored(engine) == gate.seen == ["test.a", "test.b", "test.c", "test.d"]
    assert log.pending == 0
    log.close()


def test_a_refused_batch_is_tried_again_first_and_never_overtaken(engine: Engine, tmp_path: Path) -> None:
    broken = make_engine(f"sqlite:///{tmp_path / 'empty.db'}")  # no tables: every write fails
    gate = Gate()
    log = EventLog(broken, publish=gate)
    log.queue(_ev("a"))
    assert log.flush() == [] and log.pending == 1
    log.queue(_ev("b"))
    log.flush_later()
    log.queue(_ev("c"))
    assert log.flush() == [] and log.pending == 3  # a, b and c wait, in order
    log.engine = engine
    stored = log.flush()  # nothing new: the batch left over is tried again, and stored
    assert [e.type for e in stored] == ["test.a", "test.b", "test.c"]
    assert _stored(engine) == gate.seen == ["test.a", "test.b", "test.c"] and log.pending == 0
    log.close()
    broken.dispose()


def test_the_bound_holds_while_the_store_refuses(engine: Engine, tmp_path: Path) -> None:
    broken = make_engine(f"sqlite:///{tmp_path / 'empty.db'}")
    log = EventLog(broken, max_pending=3)
    for k in range(5):
        log.queue(_ev(f"e{k}"))
        log.flush()  # refused each time
    assert (log.pending, log.dropped) == (3, 2)  # the oldest went
    log.engine = engine
    assert [e.type for e in log.flush()] == ["test.e2", "test.e3", "test.e4"]
    log.close()
    broken.dispose()


def test_close_stores_what_is_left_and_later_events_are_stored_on_the_callers_thread(engine: Engine) -> None:
    gate = Gate()
    log = EventLog(engine, publish=gate)
    gate.open.clear()
    log.queue(_ev("a"))
    log.flush_later()
    assert gate.entered.wait(10.0)
    log.queue(_ev("b"))
    closing = threading.Thread(target=log.close)
    closing.start()
    gate.open.set()
    closing.join(10.0)
    assert not closing.is_alive()
    assert _stored(engine) == ["test.a", "test.b"] and log.pending == 0
    log.queue(_ev("c"))
    assert [e.type for e in log.flush()] == ["test.c"]  # no writer any more: stored here
    log.close()  # idempotent
    assert _stored(engine) == ["test.a", "test.b", "test.c"]


def test_close_of_an_idle_writer_stores_the_last_events(engine: Engine) -> None:
    log = EventLog(engine)
    log.queue(_ev("a"))
    assert [e.type for e in log.flush()] == ["test.a"]  # the writer exists and is idle now
    log.queue(_ev("b"))  # emitted by the last tick, never handed over
    log.close()
    assert _stored(engine) == ["test.a", "test.b"] and log.pending == 0
