"""Count and log malformed payloads without ever failing (DESIGN §4, docs/wire.md).

A receiver that gets a payload :func:`protocol.codec.decode` rejects calls
``counter.record(source_key, error.reason)``: the payload is counted (total and per source
key) and logged on the ``skyring.protocol`` logger at WARNING, at most once per
``interval_s`` per source; the next log line of a source says how many were suppressed.
``record`` is thread-safe (Zenoh callbacks run on Zenoh-owned threads) and never raises.

Distinct sources are capped (``max_sources``): a flood of made-up keys is counted under
:data:`OTHER_SOURCES` instead of growing memory without bound.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["LOGGER_NAME", "OTHER_SOURCES", "MalformedCounter"]

LOGGER_NAME = "skyring.protocol"
OTHER_SOURCES = "<other>"
"""Source under which payloads are counted once ``max_sources`` distinct keys are tracked."""


@dataclass
class _Source:
    count: int = 0
    last_log_s: float | None = None
    suppressed: int = 0


class MalformedCounter:
    """Thread-safe malformed-payload counter with a per-source rate-limited logger.

    ``clock`` returns seconds (monotonic; injectable for tests), ``interval_s`` is the
    minimum time between two log lines of one source.
    """

    def __init__(
        self,
        *,
        logger: logging.Logger | None = None,
        clock: Callable[[], float] = time.monotonic,
        interval_s: float = 1.0,
        max_sources: int = 10_000,
    ) -> None:
        if not interval_s >= 0.0:
            raise ValueError(f"interval_s must be >= 0, got {interval_s}")
        if max_sources < 1:
            raise ValueError(f"max_sources must be >= 1, got {max_sources}")
        self._logger = logger if logger is not None else logging.getLogger(LOGGER_NAME)
        self._clock = clock
        self._interval_s = interval_s
        self._max_sources = max_sources
        self._lock = threading.Lock()
        self._sources: dict[str, _Source] = {}
        self._total = 0

    def record(self, source: str, reason: str) -> bool:
        """Count one malformed payload from ``source`` (a key expression); True if logged."""
        try:
            return self._record(str(source), str(reason))
        except Exception:  # the contract: malformed input is never fatal, not even here
            return False

    def _record(self, source: str, reason: str) -> bool:
        now = self._clock()
        with self._lock:
            self._total += 1
            entry = self._sources.get(source)
            if entry is None:
                if len(self._sources) >= self._max_sources:
                    source = OTHER_SOURCES
                entry = self._sources.setdefault(source, _Source())
            entry.count += 1
            if entry.last_log_s is not None and now - entry.last_log_s < self._interval_s:
                entry.suppressed += 1
                return False
            suppressed, entry.suppressed = entry.suppressed, 0
            entry.last_log_s = now
            count = entry.count
        more = f"; {suppressed} more suppressed" if suppressed else ""
        self._logger.warning("malformed payload on %s: %s (%d from this source%s)", source, reason, count, more)
        return True

    @property
    def total(self) -> int:
        """Malformed payloads counted since creation, all sources."""
        with self._lock:
            return self._total

    def count(self, source: str) -> int:
        """Malformed payloads counted for ``source`` (0 if never seen)."""
        with self._lock:
            entry = self._sources.get(source)
            return 0 if entry is None else entry.count

    def counts(self) -> dict[str, int]:
        """A snapshot ``{source: count}``."""
        with self._lock:
            return {k: v.count for k, v in self._sources.items()}
