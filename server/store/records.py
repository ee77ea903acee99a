"""Plain, frozen records returned by :mod:`server.store.repo` (never live ORM rows).

Field names are the column names of :mod:`server.store.models`, with the same units: ``*_ns``
UNIX-epoch nanoseconds, ``t_s`` mission seconds, ENU metres, radians, m/s, ``*_at`` aware
UTC datetimes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, NamedTuple

from protocol.mission import MissionSpec
from server.store.models import ApiRole, MissionState

__all__ = [
    "EventRecord",
    "MissionRecord",
    "MissionUavRecord",
    "NewToken",
    "SeqCoverage",
    "TelemetrySample",
    "TokenRecord",
    "UavRecord",
    "UavSeen",
]


@dataclass(frozen=True, slots=True)
class MissionRecord:
    """A row of ``missions``; ``spec`` is the MissionSpec's JSON object."""

    id: str
    name: str
    state: MissionState
    spec: dict[str, Any]
    architecture: str
    ordering: str
    t0_ns: int | None
    time_scale: float
    target_id: str
    created_at: datetime
    updated_at: datetime
    version: int

    def mission_spec(self) -> MissionSpec:
        """The stored spec, validated again as a :class:`MissionSpec`."""
        return MissionSpec.model_validate(self.spec)


@dataclass(frozen=True, slots=True)
class MissionUavRecord:
    """One UAV's assignment in a mission (a row of ``mission_uavs`` without the mission id).

    ``neighbour_ids``: the UAVs it listens to, in order (chain ``(ahead,)``, ring
    ``(previous, next)``); ``spacing_rad``: θ_d; ``gap_prev_rad``/``gap_next_rad``: ring gaps
    at assignment (rad) or ``None``. ``assigned_at`` ``None`` on input means "now"."""

    uav_id: str
    slot: int
    neighbour_ids: tuple[str, ...]
    spacing_rad: float
    gap_prev_rad: float | None = None
    gap_next_rad: float | None = None
    active: bool = True
    assigned_at: datetime | None = field(default=None, compare=False)


@dataclass(frozen=True, slots=True)
class UavSeen:
    """A UAV heard at wall time ``seen_ns`` (UNIX ns) in ``mode``, reporting ``mission_id``."""

    uav_id: str
    seen_ns: int
    mode: str
    mission_id: str | None = None


@dataclass(frozen=True, slots=True)
class UavRecord:
    """A row of ``uavs``."""

    id: str
    first_seen_ns: int
    last_seen_ns: int
    last_mode: str
    mission_id: str | None


@dataclass(frozen=True, slots=True)
class EventRecord:
    """A row of ``events``."""

    id: int
    mission_id: str | None
    type: str
    detail: dict[str, Any]
    actor: str | None
    result: str | None
    t_s: float | None
    stamp_ns: int
    created_at: datetime


@dataclass(frozen=True, slots=True)
class TokenRecord:
    """A row of ``api_tokens`` without its hash."""

    id: str
    name: str
    role: ApiRole
    created_at: datetime
    revoked_at: datetime | None
    last_used_at: datetime | None


@dataclass(frozen=True, slots=True)
class NewToken:
    """A token just created: its record and the plaintext, shown to the user this once."""

    record: TokenRecord
    plaintext: str = field(repr=False)


@dataclass(frozen=True, slots=True)
class TelemetrySample:
    """A row of ``telemetry`` (one received UavState) without its surrogate id."""

    mission_id: str | None
    uav_id: str
    seq: int
    t_s: float
    stamp_ns: int
    received_ns: int
    x_m: float
    y_m: float
    z_m: float
    heading_rad: float
    airspeed_mps: float
    turn_rate_radps: float
    vx_mps: float
    vy_mps: float
    mode: str
    slot: int | None
    degraded: bool
    estimate_x_mps: float
    estimate_y_mps: float
    range_m: float | None
    bearing_rad: float | None


class SeqCoverage(NamedTuple):
    """Which ``seq`` numbers of one UAV in one mission are stored.

    ``rows`` counts rows (duplicates included), ``distinct`` distinct seq values. Every
    sample from ``min_seq`` to ``max_seq`` is stored iff :attr:`complete`."""

    min_seq: int | None
    max_seq: int | None
    rows: int
    distinct: int

    @property
    def complete(self) -> bool:
        """True when every seq in [min_seq, max_seq] is present (and something is)."""
        if self.min_seq is None or self.max_seq is None:
            return False
        return self.distinct == self.max_seq - self.min_seq + 1
