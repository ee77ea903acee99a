"""Clocks for the ground-station logic (DESIGN §7): one injectable seam for time.

Link state (STYLE: active / stale / lost) is judged on a monotonic clock in seconds, so a wall
clock step cannot make a UAV look lost; messages and records carry wall time as UNIX epoch
nanoseconds (``stamp_ns``). :class:`SystemClock` reads the real clocks; :class:`ManualClock`
moves only when told to, for tests and offline replays.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol

__all__ = ["Clock", "ManualClock", "SystemClock"]


class Clock(Protocol):
    """A source of monotonic seconds and wall-clock UNIX nanoseconds."""

    def monotonic_s(self) -> float:
        """Seconds on a clock that never goes backwards (origin arbitrary)."""
        ...

    def wall_ns(self) -> int:
        """Wall-clock time as UNIX epoch nanoseconds."""
        ...


class SystemClock:
    """The process clocks: ``time.monotonic`` and ``time.time_ns``."""

    def monotonic_s(self) -> float:
        return time.monotonic()

    def wall_ns(self) -> int:
        return time.time_ns()


class ManualClock:
    """A clock that moves only with :meth:`advance`; both readings move together (thread-safe)."""

    def __init__(self, *, monotonic_s: float = 1000.0, wall_ns: int = 1_700_000_000_000_000_000) -> None:
        self._lock = threading.Lock()
        self._mono_s = float(monotonic_s)
        self._wall_ns = int(wall_ns)

    def monotonic_s(self) -> float:
        with self._lock:
            return self._mono_s

    def wall_ns(self) -> int:
        with self._lock:
            return self._wall_ns

    def advance(self, seconds: float) -> None:
        """Move both clocks forward by ``seconds`` (>= 0, finite)."""
        if not (math.isfinite(seconds) and seconds >= 0.0):
            raise ValueError(f"a clock only moves forward by a finite amount, got {seconds}")
        with self._lock:
            self._mono_s += seconds
            self._wall_ns += round(seconds * 1e9)
