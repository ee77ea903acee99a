"""The JSON text of a state sample, encoded once for every WebSocket client that sends it (DESIGN §5).

Each client's ``state`` frames are built from its own subscription (its rate, its rounds), so two
clients' frames differ, but they carry the same sample objects: the newest state of each UAV, as
relayed. Encoding every frame whole made the station encode each sample once per client (measured
2026-12-18, ``bench/pipeline.py --mode server --rate 20000 --shape burst``: one client 0.20 core,
ten clients 0.56). :class:`SampleText` remembers the text of recently encoded samples by object
identity, holding the object with its text (so an id is never reused while it is remembered), in two
generations of at most ``per_generation`` entries: a lookup tries the newer, then the older one
(moving the entry up); when the newer is full it becomes the older and the oldest is forgotten.
Memory is bounded by ``2 * per_generation`` samples and their texts.

Clients woken by the same completed round usually flush the very same samples, in the same order:
:class:`FrameText` remembers the text of the last few frames by their samples' identities (the
samples held with it), so such a frame is joined once for all of them.

Thread-safe without a lock: each step is one dict operation under the GIL, and a lost race only
encodes a sample (or joins a frame) twice.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Iterable, Sequence
from typing import Any

__all__ = ["FrameText", "SampleText"]


class SampleText:
    """``text(sample)``: ``encode(sample)`` of a sample seen recently, else encoded now (module docstring)."""

    def __init__(self, encode: Callable[[Any], str], *, per_generation: int = 8192) -> None:
        if per_generation < 1:
            raise ValueError(f"per_generation must be >= 1, got {per_generation}")
        self._encode = encode
        self._limit = per_generation
        self._new: dict[int, tuple[Any, str]] = {}
        self._old: dict[int, tuple[Any, str]] = {}
        self.encoded = 0
        """Samples encoded (misses)."""

    def text(self, sample: Any) -> str:
        """The JSON text of ``sample`` (exceptions of ``encode`` propagate, nothing is remembered)."""
        return self.texts((sample,), object, self._encode)[0]

    def texts(self, samples: Iterable[Any], struct: type | tuple[type, ...], other: Callable[[Any], str]) -> list[str]:
        """The texts of ``samples``: :meth:`text` of each instance of ``struct``, ``other(x)`` of the rest
        (one call for a frame's samples: the per-sample method call was a fifth of the frame's cost)."""
        new, old, limit, encode = self._new, self._old, self._limit, self._encode
        out: list[str] = []
        for x in samples:
            if not isinstance(x, struct):
                out.append(other(x))
                continue
            key = id(x)
            hit = new.get(key)
            if hit is None or hit[0] is not x:
                hit = old.get(key)
                if hit is None or hit[0] is not x:
                    hit = (x, encode(x))
                    self.encoded += 1
                if len(new) >= limit:
                    self._old, self._new = old, new = new, {}
                new[key] = hit
            out.append(hit[1])
        return out

    def __len__(self) -> int:
        return len(self._new) + len(self._old)


class FrameText:
    """``text(mission_id, samples, build)``: the text of a recent frame of the same mission whose samples
    were the same objects in the same order, else ``build()`` (remembered; at most ``size`` frames)."""

    def __init__(self, *, size: int = 4) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self._size = size
        self._frames: dict[tuple[str, tuple[int, ...]], tuple[list[Any], str]] = {}
        self.built = 0
        """Frames built (misses)."""

    def text(self, mission_id: str, samples: Sequence[Any], build: Callable[[], str]) -> str:
        """The frame's text (exceptions of ``build`` propagate, nothing is remembered)."""
        key = (mission_id, tuple(map(id, samples)))
        hit = self._frames.get(key)
        if hit is not None and all(map(operator.is_, hit[0], samples)):
            return hit[1]
        text = build()
        self.built += 1
        frames = self._frames
        while len(frames) >= self._size:
            frames.pop(next(iter(frames)), None)  # the oldest
        frames[key] = (list(samples), text)
        return text
