"""Typed wire messages (DESIGN §4, docs/wire.md): one versioned JSON envelope.

Every message is a JSON object ``{"kind": ..., "v": N, ...fields}``: ``kind`` names the
type (the msgspec tag), ``v`` is the type's envelope version (:func:`version_of`: 1, and 2
for :class:`Command`, :data:`COMMAND_VERSION`), and every
message carries ``stamp_ns`` (UNIX epoch nanoseconds, the sender's wall clock) and ``t_s``
(mission time in seconds, DESIGN §7: ``(now_ns - t0_ns) * 1e-9 * time_scale``).

Frames and units (STYLE): positions are local ENU metres of the mission (x east, y north,
z up), velocities are inertial ground velocities in m/s in the same frame, headings and
bearings are radians from +x counter-clockwise, turn rates rad/s (positive CCW).

Field constraints are declared with :class:`msgspec.Meta` so they are enforced in C while
decoding (:func:`protocol.codec.decode`); JSON cannot carry NaN or infinity and msgspec
rejects numbers that overflow float64, so every decoded float is finite. Construction does
not run those checks (msgspec's design); :func:`protocol.codec.encode` does, so nothing
out of contract reaches the wire. Cross-field rules (a ``Command`` with ``op="assign"``
needs its assignment fields) run in ``__post_init__``, on construction and on decode.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Final, Literal, Protocol, TypeAlias

import msgspec.structs
from msgspec import Struct

from protocol.control import ControlParams, control_params
from protocol.fields import (
    AirspeedMps,
    AngleRad,
    CommandId,
    EventType,
    FleetId,
    Id,
    MissionTimeS,
    PositionM,
    RangeM,
    Reason,
    Seq,
    Slot,
    SpacingRad,
    StampNs,
    TimeScale,
    TurnRateRadps,
    VelocityMps,
)
from protocol.mission import MissionSpec

__all__ = [
    "COMMAND_OPS",
    "COMMAND_VERSION",
    "MESSAGE_TYPES",
    "UAV_MODES",
    "WIRE_VERSION",
    "Command",
    "CommandOp",
    "CommandReply",
    "GcsEvent",
    "Message",
    "SlotPlanLike",
    "TargetState",
    "UavMode",
    "UavState",
    "assign_command",
    "check_json_finite",
    "kind_of",
    "version_of",
]

WIRE_VERSION: Final = 1
"""Envelope version of every message except :class:`Command` (docs/wire.md, versioning)."""
COMMAND_VERSION: Final = 2
"""Envelope version of :class:`Command`: 2 since an assign carries per-UAV controller parameters
(:class:`~protocol.control.ControlParams`) instead of the whole MissionSpec (docs/wire.md §3)."""

UavMode: TypeAlias = Literal["idle", "assigned", "tracking", "hold", "return", "released"]
UAV_MODES: Final[tuple[str, ...]] = ("idle", "assigned", "tracking", "hold", "return", "released")
CommandOp: TypeAlias = Literal["assign", "start", "hold", "resume", "return", "release", "abort"]
COMMAND_OPS: Final[tuple[str, ...]] = ("assign", "start", "hold", "resume", "return", "release", "abort")


class _Envelope(Struct, tag_field="kind", forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Common envelope: ``kind`` (tag), ``v``; subclasses add ``stamp_ns`` and ``t_s``."""

    v: Literal[1] = WIRE_VERSION


class UavState(_Envelope, tag="uav_state", frozen=True, kw_only=True, gc=False):
    """State of one UAV, published by its agent on ``{prefix}/uav/{uav_id}/state`` (~10 Hz).

    ``seq`` counts this UAV's state messages from 0 so receivers can count loss.
    ``x_m, y_m, z_m``: inertial ENU position (m). ``heading_rad``: from +x CCW.
    ``airspeed_mps``: commanded/applied airspeed (0..500). ``turn_rate_radps``: applied turn
    rate (|.| <= 10). ``vx_mps, vy_mps``: inertial ground velocity (m/s, ENU).
    ``estimate_x_mps, estimate_y_mps``: the adaptive estimate T-hat of T = V_T - W (m/s,
    CONTROL_SPEC §7), 0 when adaptation is off. ``range_m`` / ``bearing_rad``: distance
    and bearing (from +x CCW) of the UAV seen from the target, ``None`` with no target.
    ``degraded``: the agent runs without some input it needs (e.g. a neighbour's state).
    """

    uav_id: FleetId
    seq: Seq
    t_s: MissionTimeS
    stamp_ns: StampNs
    x_m: PositionM
    y_m: PositionM
    z_m: PositionM
    heading_rad: AngleRad
    airspeed_mps: AirspeedMps
    turn_rate_radps: TurnRateRadps
    vx_mps: VelocityMps
    vy_mps: VelocityMps
    mode: UavMode
    mission_id: FleetId | None = None
    slot: Slot | None = None
    degraded: bool = False
    estimate_x_mps: VelocityMps = 0.0
    estimate_y_mps: VelocityMps = 0.0
    range_m: RangeM | None = None
    bearing_rad: AngleRad | None = None


class TargetState(_Envelope, tag="target_state", frozen=True, kw_only=True, gc=False):
    """Track of one target on ``{prefix}/target/{target_id}/state``: ENU position (m) and
    inertial velocity (m/s) at mission time ``t_s``; ``seq`` counts from 0 per target."""

    target_id: Id
    seq: Seq
    t_s: MissionTimeS
    stamp_ns: StampNs
    x_m: PositionM
    y_m: PositionM
    vx_mps: VelocityMps
    vy_mps: VelocityMps


_ASSIGN_FIELDS: Final = (
    "mission_id",
    "slot",
    "neighbour_ids",
    "spacing_rad",
    "control",
    "t0_ns",
    "time_scale",
    "target_id",
)
_ASSIGN_OPTIONAL: Final = ("gap_prev_rad", "gap_next_rad")
"""Ring only: continuous representatives of the UAV's two gaps at assignment (CONTROL_SPEC §9.2)."""
_CLOCK_FIELDS: Final = ("t0_ns", "time_scale")


class Command(_Envelope, tag="command", frozen=True, kw_only=True):
    """A command to one agent: the payload of a ``get`` on ``{prefix}/uav/{uav_id}/cmd`` (``"v": 2``).

    ``op="assign"`` gives the UAV its mission and needs every assignment field:
    ``mission_id``, ``slot`` (0-based position in the formation, < ``control.n_uavs``),
    ``neighbour_ids`` (the UAVs it listens to, a_ij = 1, no duplicates), ``spacing_rad``
    (theta_d in (0, 2 pi]), ``control`` (its controller's parameters,
    :class:`~protocol.control.ControlParams`, checked against CONTROL_SPEC §8 on decode),
    ``t0_ns`` (mission epoch, UNIX ns) and ``time_scale`` (in (0, 1000], DESIGN §7),
    ``target_id``. For a chain, ``neighbour_ids`` is ``[ahead]`` (empty for the leader); for a
    ring ``[previous, next]`` in slot order (one id when n = 2). Optional, ring only:
    ``gap_prev_rad``/``gap_next_rad``, the continuous gaps theta_i - theta_{i-1} and
    theta_{i+1} - theta_i at assignment (CONTROL_SPEC §9.2); without them the agent takes each
    gap in [0, 2 pi), right when slots are in CCW order.

    ``start`` may carry ``t0_ns`` and ``time_scale`` to replace the assigned clock; every op
    except ``assign`` may carry ``mission_id`` (the agent refuses if it is not its mission).
    Other assignment fields on a non-assign op are rejected. The agent answers with a
    :class:`CommandReply`: an ack or a reasoned refusal.
    """

    v: Literal[2] = COMMAND_VERSION  # type: ignore[assignment]  # the one type on a newer envelope version
    op: CommandOp
    command_id: CommandId
    stamp_ns: StampNs
    t_s: MissionTimeS
    mission_id: Id | None = None
    slot: Slot | None = None
    neighbour_ids: tuple[Id, ...] | None = None
    spacing_rad: SpacingRad | None = None
    control: ControlParams | None = None
    t0_ns: StampNs | None = None
    time_scale: TimeScale | None = None
    target_id: Id | None = None
    gap_prev_rad: AngleRad | None = None
    gap_next_rad: AngleRad | None = None

    def __post_init__(self) -> None:
        if self.op == "assign":
            missing = [name for name in _ASSIGN_FIELDS if getattr(self, name) is None]
            if missing:
                raise ValueError(f"op 'assign' requires {', '.join(missing)}")
            self._check_assignment()
        else:
            allowed = ("mission_id", *_CLOCK_FIELDS) if self.op == "start" else ("mission_id",)
            extra = [
                n for n in (*_ASSIGN_FIELDS, *_ASSIGN_OPTIONAL) if n not in allowed and getattr(self, n) is not None
            ]
            if extra:
                raise ValueError(f"{', '.join(extra)} only allowed with op 'assign', not {self.op!r}")

    def _check_assignment(self) -> None:
        control, slot, neighbours = self.control, self.slot, self.neighbour_ids
        assert control is not None and slot is not None and neighbours is not None  # checked by caller
        if not isinstance(control, ControlParams):
            raise TypeError(f"control must be a protocol.control.ControlParams, got {type(control).__name__}")
        if slot >= control.n_uavs:
            raise ValueError(f"slot {slot} out of range for a formation of {control.n_uavs} UAVs")
        if len(set(neighbours)) != len(neighbours):
            raise ValueError(f"neighbour_ids has duplicates: {list(neighbours)}")


class SlotPlanLike(Protocol):
    """One UAV's place in a formation, as ``sim_core.formation.SlotPlan`` gives it (read structurally)."""

    @property
    def slot(self) -> int: ...
    @property
    def neighbour_ids(self) -> tuple[str, ...]: ...
    @property
    def spacing_rad(self) -> float: ...
    @property
    def gap_prev_rad(self) -> float | None: ...
    @property
    def gap_next_rad(self) -> float | None: ...


def assign_command(
    plan: SlotPlanLike,
    *,
    command_id: str,
    stamp_ns: int,
    t_s: float,
    mission_id: str,
    spec: MissionSpec,
    t0_ns: int,
    time_scale: float,
    target_id: str,
) -> Command:
    """The per-UAV assign that gives a UAV its place in the formation flown as ``spec``.

    ``plan`` (a ``sim_core.formation.SlotPlan``) gives the slot, neighbours, theta_d and ring
    gaps; ``spec`` the controller's parameters (:func:`protocol.control.control_params`).
    """
    return Command(
        op="assign",
        command_id=command_id,
        stamp_ns=stamp_ns,
        t_s=t_s,
        mission_id=mission_id,
        slot=plan.slot,
        neighbour_ids=tuple(plan.neighbour_ids),
        spacing_rad=plan.spacing_rad,
        control=control_params(spec),
        t0_ns=t0_ns,
        time_scale=time_scale,
        target_id=target_id,
        gap_prev_rad=plan.gap_prev_rad,
        gap_next_rad=plan.gap_next_rad,
    )


class CommandReply(_Envelope, tag="command_reply", frozen=True, kw_only=True, gc=False):
    """The agent's answer to a :class:`Command`: ``ok`` with empty ``reason`` (ack), or
    ``ok=False`` with a non-empty ``reason`` (refusal). ``mode`` is the UAV's mode after
    the command was handled (unchanged on refusal)."""

    command_id: CommandId
    uav_id: Id
    ok: bool
    reason: Reason
    stamp_ns: StampNs
    t_s: MissionTimeS
    mode: UavMode

    def __post_init__(self) -> None:
        if self.ok and self.reason:
            raise ValueError("reason must be empty when ok is true")
        if not self.ok and not self.reason.strip():
            raise ValueError("a refusal (ok false) needs a non-empty reason")


class GcsEvent(_Envelope, tag="gcs_event", frozen=True, kw_only=True):
    """A ground-station event on ``{prefix}/gcs/events``: ``type`` (e.g. ``mission.started``,
    ``uav.lost``, ``replan``), the mission it concerns (or ``None``) and a free JSON
    object ``detail`` (numbers in it are finite like everywhere else)."""

    type: EventType
    mission_id: Id | None
    detail: dict[str, Any]
    stamp_ns: StampNs
    t_s: MissionTimeS

    def __post_init__(self) -> None:
        check_json_finite(self.detail, "detail")


_MAX_DETAIL_DEPTH: Final = 32


def check_json_finite(value: Any, where: str, *, depth: int = 0) -> None:
    """Raise ValueError naming the place (``where.key[i]``) of a NaN/inf anywhere in a free JSON
    value, or nesting deeper than 32 levels (msgspec would write NaN/inf as null). The one home
    of the check: event details on the wire and in the store."""
    if depth > _MAX_DETAIL_DEPTH:
        raise ValueError(f"{where} is nested deeper than {_MAX_DETAIL_DEPTH} levels")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where} is {value!r}: numbers must be finite")
    elif isinstance(value, Mapping):
        for k, item in value.items():
            check_json_finite(item, f"{where}.{k}", depth=depth + 1)
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            check_json_finite(item, f"{where}[{i}]", depth=depth + 1)


Message: TypeAlias = UavState | TargetState | Command | CommandReply | GcsEvent
MESSAGE_TYPES: Final[tuple[type[Message], ...]] = (UavState, TargetState, Command, CommandReply, GcsEvent)


def kind_of(message_type: type[Struct]) -> str:
    """The ``kind`` tag of a message type, e.g. ``kind_of(UavState) == "uav_state"``."""
    tag = message_type.__struct_config__.tag
    assert isinstance(tag, str)
    return tag


def version_of(message_type: type[Struct]) -> int:
    """The envelope version ``v`` of a message type: 1, and 2 for :class:`Command`."""
    (v,) = (f.default for f in msgspec.structs.fields(message_type) if f.name == "v")
    assert isinstance(v, int)
    return v
