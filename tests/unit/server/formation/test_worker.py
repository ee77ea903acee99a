"""The manager worker: jobs in order on one thread, ticks between them, errors reported not fatal."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest

from server.formation.worker import ManagerWorker, WorkerStopped
from tests.waiting import wait_until


def _wait(cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    return wait_until(cond, timeout_s, 0.005)


def test_jobs_run_in_order_on_one_thread_and_ticks_run_between() -> None:
    ticks: list[str] = []
    w = ManagerWorker(lambda: ticks.append(threading.current_thread().name), period_s=0.01)
    w.start()
    try:
        order: list[int] = []
        futures = [w.submit(lambda i=i: (order.append(i), threading.current_thread().name)[1]) for i in range(50)]
        names = {f.result(timeout=5) for f in futures}
        assert order == list(range(50))
        assert names == {"skyring-manager"}
        assert _wait(lambda: len(ticks) >= 5)
        assert set(ticks) == {"skyring-manager"}
    finally:
        assert w.stop()


def test_a_failing_job_reports_through_its_future_and_the_worker_goes_on() -> None:
    w = ManagerWorker(lambda: None, period_s=0.05)
    w.start()
    try:

        def boom() -> None:
            raise ValueError("bad input")

        with pytest.raises(ValueError, match="bad input"):
            w.submit(boom).result(timeout=5)
        assert w.submit(lambda: 42).result(timeout=5) == 42
    finally:
        w.stop()


def test_a_failing_tick_is_counted_and_ticking_continues() -> None:
    calls = []

    def tick() -> None:
        calls.append(1)
        raise RuntimeError("tick bug")

    w = ManagerWorker(tick, period_s=0.01)
    w.start()
    try:
        assert _wait(lambda: w.tick_errors >= 3)
        assert w.submit(lambda: "still alive").result(timeout=5) == "still alive"
    finally:
        w.stop()


def test_jobs_after_stop_fail_with_worker_stopped() -> None:
    w = ManagerWorker(lambda: None, period_s=0.05)
    w.start()
    assert w.stop()
    assert not w.alive
    with pytest.raises(WorkerStopped):
        w.submit(lambda: 1).result(timeout=1)


def test_a_long_job_delays_ticks_but_never_overlaps_them() -> None:
    inside = threading.Event()
    overlaps = []

    def tick() -> None:
        if inside.is_set():
            overlaps.append(1)

    w = ManagerWorker(tick, period_s=0.005)
    w.start()
    try:

        def long_job() -> None:
            inside.set()
            time.sleep(0.1)
            inside.clear()

        w.submit(long_job).result(timeout=5)
        before = w.ticks
        assert _wait(lambda: w.ticks > before + 2)
        assert overlaps == []
    finally:
        w.stop()


def test_period_must_be_positive() -> None:
    with pytest.raises(ValueError, match="period_s"):
        ManagerWorker(lambda: None, period_s=0)


def test_tick_quantiles_are_of_the_recent_ticks_nearest_rank() -> None:
    w = ManagerWorker(lambda: None)
    assert w.tick_quantiles() == {}
    w.recent_ticks_s.extend([0.001 * k for k in range(1, 101)])  # 1..100 ms
    assert w.tick_quantiles() == {0.5: 0.05, 0.99: 0.099, 1.0: 0.1}
    w.recent_ticks_s.extend([1.0] * w.recent_ticks_s.maxlen)  # type: ignore[operator]
    assert w.tick_quantiles((0.5,)) == {0.5: 1.0}  # the old ones have left the window
