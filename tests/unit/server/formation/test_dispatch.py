"""The dispatcher thread of commands the manager does not wait for (server/formation/dispatch.py)."""

from __future__ import annotations

import threading

import pytest

from server.formation.dispatch import Dispatcher


def test_jobs_run_in_order_on_one_thread_and_give_their_results() -> None:
    d = Dispatcher("test-dispatch")
    seen: list[tuple[int, str]] = []
    gate = threading.Event()
    first = d.submit(lambda: gate.wait(10.0) and seen.append((0, threading.current_thread().name)))
    rest = [d.submit(lambda k=k: seen.append((k, threading.current_thread().name)) or k * k) for k in range(1, 5)]
    assert not first.done() and not any(f.done() for f in rest)  # queued behind the first
    gate.set()
    assert [f.result(10.0) for f in rest] == [1, 4, 9, 16]
    assert [k for k, _ in seen] == [0, 1, 2, 3, 4] and {n for _, n in seen} == {"test-dispatch"}
    d.close()


def test_a_failing_job_keeps_its_exception_and_the_thread_goes_on() -> None:
    d = Dispatcher()

    def boom() -> None:
        raise ValueError("no such UAV")

    failed = d.submit(boom)
    after = d.submit(lambda: "still here")
    with pytest.raises(ValueError, match="no such UAV"):
        failed.result(10.0)
    assert after.result(10.0) == "still here"
    d.close()


def test_a_closed_dispatcher_refuses_jobs_after_finishing_the_queued_ones() -> None:
    d = Dispatcher()
    queued = d.submit(lambda: 7)
    d.close(10.0)
    assert queued.result(0) == 7
    with pytest.raises(RuntimeError, match="closed"):
        d.submit(lambda: 8)
    Dispatcher().close()  # never started: nothing to join
