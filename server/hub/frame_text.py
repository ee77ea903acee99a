"""The JSON text of a state frame, encoded once for every WebSocket client that sends it (DESIGN §5).

Each client's ``state`` frames are built from its own subscription (its rate, its rounds), but
clients woken by the same completed round flush the very same samples in the same order: the
newest state of each UAV, as relayed. Encoding every frame for each client made the station encode
each sample once per client (measured 2026-12-18, ``bench/pipeline.py --mode server --rate 20000
--shape burst``: one client 0.20 core, ten clients 0.56). :class:`FrameText` remembers the text of
the last few frames with their samples, and a frame whose samples are the very same objects, in the
same order, of the same mission, gets that text instead of being encoded again.

An object is held with the text it was encoded to, so it is never taken for another that had its
id. Only frames ``remember(samples)`` accepts are kept (frozen samples: an object's text never
changes). Memory is bounded by ``size`` frames.

Thread-safe without a lock: each step is one list operation under the GIL, and a lost race only
encodes a frame twice.
"""

from __future__ import annotations

import operator
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["FrameText"]


def _always(samples: Sequence[Any]) -> bool:
    return True


class FrameText:
    """``text(mission_id, samples, build)``: the text of a recent frame of the same mission whose samples
    were the same objects in the same order, else ``build()`` — remembered (at most ``size`` frames)
    when ``remember(samples)``."""

    def __init__(self, *, size: int = 4, remember: Callable[[Sequence[Any]], bool] = _always) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self._frames: deque[tuple[str, list[Any], str]] = deque(maxlen=size)
        self._remember = remember
        self.built = 0
        """Frames built (misses)."""

    def text(self, mission_id: str, samples: Sequence[Any], build: Callable[[], str]) -> str:
        """The frame's text (exceptions of ``build`` or ``remember`` propagate, nothing is remembered)."""
        n = len(samples)
        for mission, held, text in tuple(self._frames):  # a copy: another thread may append meanwhile
            # one identity pass (C): a frame of another round fails at its first sample
            if mission == mission_id and len(held) == n and all(map(operator.is_, held, samples)):
                return text
        text = build()
        self.built += 1
        if self._remember(samples):
            self._frames.append((mission_id, list(samples), text))
        return text
