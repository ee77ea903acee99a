"""Constrained field types of the wire messages (DESIGN §4, docs/wire.md), units in the names.

Declared with :class:`msgspec.Meta` so msgspec enforces them in C while decoding
(:func:`protocol.codec.decode`). Shared by :mod:`protocol.messages` and :mod:`protocol.control`.
"""

from __future__ import annotations

import math
from typing import Annotated, Final

from msgspec import Meta

from protocol.clock import TIME_SCALE_MAX
from protocol.constraints import deferred_pattern
from protocol.keys import ID_REGEX

__all__ = [
    "AirspeedMps",
    "AngleRad",
    "CommandId",
    "EventType",
    "FleetId",
    "Id",
    "MissionTimeS",
    "PositionM",
    "RangeM",
    "Reason",
    "Seq",
    "Slot",
    "SpacingRad",
    "StampNs",
    "TimeScale",
    "TurnRateRadps",
    "VelocityMps",
]

_I64_MAX: Final = 2**63 - 1
TWO_PI: Final = 2.0 * math.pi

# msgspec applies ``pattern`` with re.search, where "$" also matches before a final "\n":
# use "\Z" so "uav-1\n" is rejected.
Id = Annotated[str, Meta(pattern=ID_REGEX.removesuffix("$") + r"\Z")]
"""An id usable as one Zenoh key chunk (protocol.keys.ID_REGEX)."""
FleetId = Annotated[str, deferred_pattern(ID_REGEX.removesuffix("$") + r"\Z", min_length=1, max_length=63)]
"""An :data:`Id` of the fleet's hot path (UavState): the same rule, its pattern checked after decoding
against the ids already proven (protocol.constraints "Deferred patterns")."""
CommandId = Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9._:-]{0,127}\Z")]
"""Opaque id chosen by the commander, echoed in the reply (e.g. a UUID or a ULID)."""
EventType = Annotated[str, Meta(pattern=r"^[a-z][a-z0-9_.-]{0,63}\Z")]
"""Event type, e.g. ``mission.started``, ``uav.lost``."""
Seq = Annotated[int, Meta(ge=0, le=_I64_MAX)]
StampNs = Annotated[int, Meta(ge=0, le=_I64_MAX)]
"""UNIX epoch time in nanoseconds."""
MissionTimeS = Annotated[float, Meta(ge=-1e12, le=1e12)]
"""Mission time in seconds; negative before the mission epoch t0."""
PositionM = Annotated[float, Meta(ge=-1e8, le=1e8)]
"""ENU coordinate in metres."""
VelocityMps = Annotated[float, Meta(ge=-1000.0, le=1000.0)]
"""ENU ground-velocity component in m/s."""
AirspeedMps = Annotated[float, Meta(ge=0.0, le=500.0)]
TurnRateRadps = Annotated[float, Meta(ge=-10.0, le=10.0)]
AngleRad = Annotated[float, Meta(ge=-1e9, le=1e9)]
"""Any finite angle in radians (not wrapped); the bound only excludes absurd magnitudes."""
RangeM = Annotated[float, Meta(ge=0.0, le=1e9)]
Slot = Annotated[int, Meta(ge=0, le=100_000)]
SpacingRad = Annotated[float, Meta(gt=0.0, le=TWO_PI)]
TimeScale = Annotated[float, Meta(gt=0.0, le=TIME_SCALE_MAX)]
Reason = Annotated[str, Meta(max_length=1000)]
