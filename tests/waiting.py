"""Polling for tests: wait for a condition instead of sleeping a fixed time."""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["wait_until"]


def wait_until(cond: Callable[[], bool], timeout_s: float = 10.0, every_s: float = 0.05) -> bool:
    """Poll ``cond`` every ``every_s`` s until it holds or ``timeout_s`` pass; at the deadline, its last answer."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(every_s)
    return cond()
