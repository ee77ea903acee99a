"""Malformed-payload counting and rate-limited logging (protocol.malformed, DESIGN §4)."""

from __future__ import annotations

import logging
import threading

import pytest

from protocol.malformed import LOGGER_NAME, OTHER_SOURCES, MalformedCounter


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


A = "skyring/uav/uav-1/state"
B = "skyring/uav/uav-2/state"


def _lines(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == LOGGER_NAME]


def test_counts_total_and_per_source() -> None:
    counter = MalformedCounter(clock=FakeClock())
    for _ in range(3):
        counter.record(A, "not JSON")
    counter.record(B, "unknown kind")
    assert counter.total == 4
    assert counter.count(A) == 3
    assert counter.count(B) == 1
    assert counter.count("never/seen") == 0
    assert counter.counts() == {A: 3, B: 1}


def test_logs_at_most_once_per_second_per_source(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger=LOGGER_NAME)
    clock = FakeClock()
    counter = MalformedCounter(clock=clock)
    assert counter.record(A, "first") is True
    logged = []
    for dt in (0.1, 0.2, 0.5, 0.999):
        clock.now = 1000.0 + dt
        logged.append(counter.record(A, "again"))
    assert logged == [False, False, False, False]
    assert counter.record(B, "other source has its own budget") is True
    clock.now = 1001.0
    assert counter.record(A, "after one second") is True
    assert counter.total == 7
    assert _lines(caplog) == [
        f"malformed payload on {A}: first (1 from this source)",
        f"malformed payload on {B}: other source has its own budget (1 from this source)",
        f"malformed payload on {A}: after one second (6 from this source; 4 more suppressed)",
    ]
    assert all(r.levelno == logging.WARNING for r in caplog.records)


def test_interval_restarts_from_the_last_logged_line(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger=LOGGER_NAME)
    clock = FakeClock()
    counter = MalformedCounter(clock=clock)
    results = []
    for t in (0.0, 0.6, 1.2, 1.8, 2.4):  # logs at 0.0, 1.2 and 2.4
        clock.now = 1000.0 + t
        results.append(counter.record(A, "x"))
    assert results == [True, False, True, False, True]
    assert len(_lines(caplog)) == 3


def test_custom_interval_and_logger(caplog: pytest.LogCaptureFixture) -> None:
    logger = logging.getLogger("test.malformed.custom")
    caplog.set_level(logging.WARNING, logger="test.malformed.custom")
    clock = FakeClock()
    counter = MalformedCounter(logger=logger, clock=clock, interval_s=10.0)
    counter.record(A, "x")
    clock.now += 9.9
    assert counter.record(A, "x") is False
    clock.now += 0.1
    assert counter.record(A, "x") is True
    assert [r.name for r in caplog.records] == ["test.malformed.custom"] * 2


def test_never_raises_even_if_logging_fails() -> None:
    class BrokenLogger(logging.Logger):
        def warning(self, *args: object, **kwargs: object) -> None:
            raise RuntimeError("disk full")

    class BadStr:
        def __str__(self) -> str:
            raise RuntimeError("no str")

    counter = MalformedCounter(logger=BrokenLogger("broken"), clock=FakeClock())
    assert counter.record(A, "x") is False
    assert counter.count(A) == 1  # counted before the log attempt
    assert counter.record(BadStr(), "x") is False  # type: ignore[arg-type]
    assert counter.total == 1


def test_distinct_sources_are_capped() -> None:
    counter = MalformedCounter(clock=FakeClock(), max_sources=2)
    for key in ("a", "b", "c", "d", "a"):
        counter.record(key, "x")
    assert counter.counts() == {"a": 2, "b": 1, OTHER_SOURCES: 2}
    assert counter.total == 5


def test_thread_safe_counting() -> None:
    counter = MalformedCounter(clock=FakeClock())
    per_thread, n_threads = 2000, 4

    def work(i: int) -> None:
        for _ in range(per_thread):
            counter.record(f"k{i % 2}", "x")

    threads = [threading.Thread(target=work, args=(i,)) for i in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert not any(t.is_alive() for t in threads)
    assert counter.total == per_thread * n_threads
    assert counter.counts() == {"k0": 2 * per_thread, "k1": 2 * per_thread}


@pytest.mark.parametrize(
    ("kwargs", "message"), [({"interval_s": -1.0}, "interval_s"), ({"max_sources": 0}, "max_sources")]
)
def test_rejects_bad_settings(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        MalformedCounter(**kwargs)  # type: ignore[arg-type]
