"""Typed wire messages (DESIGN §4, docs/wire.md): one versioned JSON envelope.

Every message is a JSON object ``{"kind": ..., "v": 1, ...fields}``: ``kind`` names the
type (the msgspec tag), ``v`` is the envelope version (:data:`WIRE_VERSION`), and every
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

import hashlib
import math
import threading
from collections import OrderedDict
from typing import Annotated, Any, Final, Literal, TypeAlias

import msgspec
from msgspec import Meta, Struct
from pydantic import ValidationError as PydanticValidationError

from protocol.keys import ID_REGEX
from sim_core.angles import TWO_PI
from sim_core.formation import SlotPlan
from sim_core.mission import MissionSpec

__all__ = [
    "COMMAND_OPS",
    "MESSAGE_TYPES",
    "UAV_MODES",
    "WIRE_VERSION",
    "Command",
    "CommandOp",
    "CommandReply",
    "GcsEvent",
    "Message",
    "TargetState",
    "UavMode",
    "UavState",
    "assign_command",
    "kind_of",
]

WIRE_VERSION: Final = 1
"""Envelope version written by this code and the only one it reads (docs/wire.md, versioning)."""

_I64_MAX: Final = 2**63 - 1

# --- field types (units in the names; ranges documented in docs/wire.md) ----------------
# msgspec applies ``pattern`` with re.search, where "$" also matches before a final "\n":
# use "\Z" so "uav-1\n" is rejected.
Id = Annotated[str, Meta(pattern=ID_REGEX.removesuffix("$") + r"\Z")]
"""An id usable as one Zenoh key chunk (protocol.keys.ID_REGEX)."""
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
TimeScale = Annotated[float, Meta(gt=0.0, le=1000.0)]
Reason = Annotated[str, Meta(max_length=1000)]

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

    uav_id: Id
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
    mission_id: Id | None = None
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
    "spec",
    "t0_ns",
    "time_scale",
    "target_id",
)
_ASSIGN_OPTIONAL: Final = ("gap_prev_rad", "gap_next_rad")
"""Ring only: continuous representatives of the UAV's two gaps at assignment (CONTROL_SPEC §9.2)."""
_CLOCK_FIELDS: Final = ("t0_ns", "time_scale")


class Command(_Envelope, tag="command", frozen=True, kw_only=True):
    """A command to one agent: the payload of a ``get`` on ``{prefix}/uav/{uav_id}/cmd``.

    ``op="assign"`` gives the UAV its mission and needs every assignment field:
    ``mission_id``, ``slot`` (0-based position in the formation, < number of UAVs in
    ``spec``), ``neighbour_ids`` (the UAVs it listens to, a_ij = 1, all in ``spec.uavs``,
    no duplicates), ``spacing_rad`` (theta_d in (0, 2 pi]), ``spec`` (the validated
    :class:`~sim_core.mission.MissionSpec`), ``t0_ns`` (mission epoch, UNIX ns) and
    ``time_scale`` (in (0, 1000], DESIGN §7), ``target_id``. For a chain, ``neighbour_ids`` is
    ``[ahead]`` (empty for the leader); for a ring ``[previous, next]`` in slot order (one id when
    n = 2). Optional, ring only: ``gap_prev_rad``/``gap_next_rad``, the continuous gaps
    theta_i - theta_{i-1} and theta_{i+1} - theta_i at assignment (CONTROL_SPEC §9.2); without
    them the agent takes each gap in [0, 2 pi), right when slots are in CCW order.

    ``start`` may carry ``t0_ns`` and ``time_scale`` to replace the assigned clock; every op
    except ``assign`` may carry ``mission_id`` (the agent refuses if it is not its mission).
    Other assignment fields on a non-assign op are rejected. The agent answers with a
    :class:`CommandReply`: an ack or a reasoned refusal.
    """

    op: CommandOp
    command_id: CommandId
    stamp_ns: StampNs
    t_s: MissionTimeS
    mission_id: Id | None = None
    slot: Slot | None = None
    neighbour_ids: tuple[Id, ...] | None = None
    spacing_rad: SpacingRad | None = None
    spec: MissionSpec | None = None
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
        spec, slot, neighbours = self.spec, self.slot, self.neighbour_ids
        assert spec is not None and slot is not None and neighbours is not None  # checked by caller
        if not isinstance(spec, MissionSpec):
            raise TypeError(f"spec must be a sim_core.mission.MissionSpec, got {type(spec).__name__}")
        if slot >= spec.n_uavs:
            raise ValueError(f"slot {slot} out of range for a spec with {spec.n_uavs} UAVs")
        if len(set(neighbours)) != len(neighbours):
            raise ValueError(f"neighbour_ids has duplicates: {list(neighbours)}")
        known = {u.id for u in spec.uavs}
        unknown = [n for n in neighbours if n not in known]
        if unknown:
            raise ValueError(f"neighbour_ids {unknown} are not in spec.uavs")


def assign_command(
    plan: SlotPlan,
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
    """The assign command that gives a UAV its place in a formation (``sim_core.formation.SlotPlan``)."""
    return Command(
        op="assign",
        command_id=command_id,
        stamp_ns=stamp_ns,
        t_s=t_s,
        mission_id=mission_id,
        slot=plan.slot,
        neighbour_ids=tuple(plan.neighbour_ids),
        spacing_rad=plan.spacing_rad,
        spec=spec,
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
        _check_json_finite(self.detail, "detail", depth=0)


_MAX_DETAIL_DEPTH: Final = 32


def _check_json_finite(value: Any, where: str, *, depth: int) -> None:
    """Reject NaN/inf anywhere in a free JSON value (msgspec would write them as null)."""
    if depth > _MAX_DETAIL_DEPTH:
        raise ValueError(f"{where} is nested deeper than {_MAX_DETAIL_DEPTH} levels")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where} is {value!r}: numbers must be finite")
    elif isinstance(value, dict):
        for k, item in value.items():
            _check_json_finite(item, f"{where}.{k}", depth=depth + 1)
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_json_finite(item, f"{where}[{i}]", depth=depth + 1)


Message: TypeAlias = UavState | TargetState | Command | CommandReply | GcsEvent
MESSAGE_TYPES: Final[tuple[type[Message], ...]] = (UavState, TargetState, Command, CommandReply, GcsEvent)


def kind_of(message_type: type[Struct]) -> str:
    """The ``kind`` tag of a message type, e.g. ``kind_of(UavState) == "uav_state"``."""
    tag = message_type.__struct_config__.tag
    assert isinstance(tag, str)
    return tag


def enc_hook(obj: Any) -> Any:
    """msgspec hook: MissionSpec -> its JSON object (pydantic ``mode="json"``)."""
    if isinstance(obj, MissionSpec):
        return obj.model_dump(mode="json")
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_SPEC_CACHE: OrderedDict[bytes, MissionSpec] = OrderedDict()
_SPEC_CACHE_SIZE: Final = 16
_SPEC_CACHE_LOCK = threading.Lock()


def _validated_spec(obj: dict[str, Any]) -> MissionSpec:
    """Validate a spec once per distinct content: an assign to each of N UAVs carries the same
    spec, and a host of N vehicles would otherwise validate and keep N copies (frozen, so shared)."""
    digest = hashlib.blake2b(msgspec.json.encode(obj, order="sorted"), digest_size=16).digest()
    with _SPEC_CACHE_LOCK:
        hit = _SPEC_CACHE.get(digest)
        if hit is not None:
            _SPEC_CACHE.move_to_end(digest)
            return hit
    spec = MissionSpec.model_validate(obj)
    with _SPEC_CACHE_LOCK:
        _SPEC_CACHE[digest] = spec
        while len(_SPEC_CACHE) > _SPEC_CACHE_SIZE:
            _SPEC_CACHE.popitem(last=False)
    return spec


def dec_hook(type_: type, obj: Any) -> Any:
    """msgspec hook: a JSON object -> validated MissionSpec, with the first error as reason."""
    if type_ is MissionSpec:
        if not isinstance(obj, dict):
            raise TypeError(f"spec must be a JSON object, got {type(obj).__name__}")
        try:
            return _validated_spec(obj)
        except PydanticValidationError as e:
            errors = e.errors(include_url=False)
            first = errors[0]
            where = ".".join(str(p) for p in first["loc"])
            text = str(first["msg"]).removeprefix("Value error, ")
            more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
            raise ValueError(f"invalid spec: {where + ': ' if where else ''}{text}{more}") from None
    raise NotImplementedError(f"cannot decode {type_!r}")
