"""Mission clock shared by every process (DESIGN §7).

A mission starts at the epoch ``t0_ns`` (UNIX ns, carried by the assign Command) and runs
at ``time_scale`` (1.0 = real time). Each process derives mission time from its own wall
clock, so messages carry both ``stamp_ns`` (wall) and ``t_s`` (mission).
"""

from __future__ import annotations

import time

__all__ = ["mission_time_s", "now_ns"]


def now_ns() -> int:
    """Wall-clock time as UNIX epoch nanoseconds: the ``stamp_ns`` of a message."""
    return time.time_ns()


def mission_time_s(now_ns: int, *, t0_ns: int, time_scale: float) -> float:
    """Mission time in seconds: ``(now_ns - t0_ns) * 1e-9 * time_scale`` (negative before t0)."""
    if not time_scale > 0.0:
        raise ValueError(f"time_scale must be > 0, got {time_scale}")
    return (now_ns - t0_ns) * 1e-9 * time_scale
