"""Process plumbing shared by the long-running commands: signals, argument types, errors."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType

__all__ = ["die_with_parent", "fail", "on_shutdown", "positive_float", "vec2"]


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


def vec2(text: str) -> tuple[float, float]:
    """argparse type for ``X,Y`` with finite numbers."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers), got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return x, y


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return x


def fail(command: str, msg: str) -> int:
    """One line on stderr, exit status 2 (bad input)."""
    sys.stderr.write(f"skyring {command}: error: {msg}\n")
    return 2


def die_with_parent() -> None:
    """``preexec_fn`` for child processes: on Linux, SIGTERM the child when its parent dies.

    ``skyring demo`` starts its children in their own sessions (Ctrl-C reaches the demo only,
    which stops them in order); should the demo itself be killed with SIGKILL, the kernel still
    tells every child to stop, so none is left running. Elsewhere it does nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
