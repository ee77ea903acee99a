"""skyring/runtime.py ``on_shutdown``: a signal calls ``stop`` on a thread of its own, never inside
the handler (a ``skyring router`` deadlocked there: the handler's ``Event.set`` waited for the lock
its own main thread held inside ``Event.wait``)."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator

import pytest

from skyring.runtime import on_shutdown


@pytest.fixture
def restore_handlers() -> Iterator[None]:
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in saved.items():
            signal.signal(s, h)


@pytest.mark.usefixtures("restore_handlers")
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_calls_stop_off_the_main_thread_once_per_signal(signum: int) -> None:
    called: list[str] = []
    done = threading.Event()

    def stop() -> None:
        called.append(threading.current_thread().name)
        if len(called) == 2:
            done.set()

    on_shutdown(stop)
    os.kill(os.getpid(), signum)
    os.kill(os.getpid(), signum)
    assert done.wait(10.0), called
    assert called == ["skyring-shutdown", "skyring-shutdown"]


@pytest.mark.usefixtures("restore_handlers")
def test_signals_while_the_main_thread_waits_on_the_stop_event_end_the_wait() -> None:
    stop = threading.Event()
    on_shutdown(stop.set)
    timer = threading.Timer(0.2, lambda: [os.kill(os.getpid(), signal.SIGTERM) for _ in range(50)])
    timer.start()
    try:
        for _ in range(100):  # the router's loop: a timed wait, the handler runs between two
            if stop.wait(0.1):
                break
        assert stop.is_set()
    finally:
        timer.cancel()
