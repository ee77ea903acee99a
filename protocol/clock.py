"""Mission clock shared by every process (DESIGN §7).

A mission starts at the epoch ``t0_ns`` (UNIX ns, carried by the assign Command) and runs
at ``time_scale`` (1.0 = real time). Each process derives mission time from its own wall
clock, so messages carry both ``stamp_ns`` (wall) and ``t_s`` (mission).
"""

from __future__ import annotations

import math
import time
from typing import Final

__all__ = ["TIME_SCALE_MAX", "check_time_scale", "mission_time_s", "now_ns"]

TIME_SCALE_MAX: Final = 1000.0
"""Largest accepted ``time_scale`` (DESIGN §7): the range is (0, TIME_SCALE_MAX]."""


def check_time_scale(time_scale: float, *, name: str = "time_scale") -> float:
    """Return ``time_scale`` if it is finite and in (0, 1000], else raise ValueError saying so
    (``name``: what the message calls it, e.g. the CLI option ``--time-scale``).

    The one home of the range: the ground station, the store, the swarm and the target
    simulator check with it, and the wire type :data:`protocol.fields.TimeScale` and the API's
    start body use the bound.
    """
    if not (math.isfinite(time_scale) and 0.0 < time_scale <= TIME_SCALE_MAX):
        raise ValueError(f"{name} must be in (0, {TIME_SCALE_MAX:g}], got {time_scale}")
    return time_scale


def now_ns() -> int:
    """Wall-clock time as UNIX epoch nanoseconds: the ``stamp_ns`` of a message."""
    return time.time_ns()


def mission_time_s(now_ns: int, *, t0_ns: int, time_scale: float) -> float:
    """Mission time in seconds: ``(now_ns - t0_ns) * 1e-9 * time_scale`` (negative before t0)."""
    if not time_scale > 0.0:
        raise ValueError(f"time_scale must be > 0, got {time_scale}")
    return (now_ns - t0_ns) * 1e-9 * time_scale
