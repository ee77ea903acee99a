"""Process plumbing shared by the long-running commands: signals, argument types, errors."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys

from protocol.shutdown import on_shutdown  # re-exported: every command's signal plumbing

__all__ = ["die_with_parent", "fail", "on_shutdown", "positive_float", "vec2"]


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
