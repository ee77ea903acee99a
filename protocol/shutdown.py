"""Clean shutdown on SIGINT / SIGTERM for every long-running process (the ``skyring`` commands and the
station's storage worker, which must not import the command-line package)."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Callable
from types import FrameType

__all__ = ["on_shutdown"]


def on_shutdown(stop: Callable[[], None]) -> None:
    """Call ``stop`` on SIGINT or SIGTERM (clean shutdown, no traceback), on a thread of its own.

    The handler itself only writes a byte to a pipe (no lock taken): Python runs a handler in the
    main thread between two bytecodes, and a ``stop`` such as ``Event.set`` called there deadlocks
    when the signal lands while the main thread holds that event's lock inside ``Event.wait``
    (seen: a ``skyring router`` that never ended on SIGTERM). A daemon thread reads the pipe and
    calls ``stop``, once per signal."""
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)

    def waiter() -> None:
        while True:
            try:
                if not os.read(read_fd, 1):
                    return
            except OSError:
                return
            stop()

    threading.Thread(target=waiter, name="skyring-shutdown", daemon=True).start()

    def handler(signum: int, frame: FrameType | None) -> None:
        with contextlib.suppress(OSError):  # a full pipe: a stop is pending already
            os.write(write_fd, b"\0")

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
