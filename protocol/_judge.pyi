"""Types of the compiled usual case of the plausibility judge (protocol/_judge.c)."""

from collections.abc import Mapping, Sequence
from typing import Any

def setup(state_type: type, track_type: type, limits_type: type, /) -> None: ...
def usual(
    states: Sequence[Any],
    start: int,
    received_s: float,
    tracks: dict[str, Any],
    limits: Mapping[Any, Any],
    default: Any,
    /,
) -> int: ...
