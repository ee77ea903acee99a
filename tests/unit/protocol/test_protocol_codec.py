"""Wire codec and message validation (protocol.codec, protocol.messages; DESIGN §4)."""

from __future__ import annotations

import contextlib
import json
import math
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.codec import DEFAULT_MAX_BYTES, ENCODING, MAX_COMMAND_BYTES, DecodeError, EncodeError, decode, encode
from protocol.control import ControlParams, control_params
from protocol.messages import (
    MESSAGE_TYPES,
    Command,
    CommandReply,
    GcsEvent,
    Message,
    TargetState,
    UavState,
    kind_of,
)
from protocol.presets import load_preset

STAMP = 1_765_000_000_000_000_000
SPEC = load_preset("paper-4uav-ring")
CONTROL = control_params(SPEC)


def state(**over: Any) -> UavState:
    fields: dict[str, Any] = dict(
        uav_id="uav-1", seq=7, t_s=12.5, stamp_ns=STAMP, x_m=300.0, y_m=-1.25, z_m=120.0,
        heading_rad=1.5707963267948966, airspeed_mps=20.0, turn_rate_radps=-0.0667, vx_mps=0.01,
        vy_mps=19.99, mode="tracking", mission_id="m-1", slot=2, degraded=True,
        estimate_x_mps=0.5, estimate_y_mps=-0.25, range_m=300.0, bearing_rad=0.0,
    )  # fmt: skip
    fields.update(over)
    return UavState(**fields)


def assign(**over: Any) -> Command:
    fields: dict[str, Any] = dict(
        op="assign", command_id="c-1", stamp_ns=STAMP, t_s=-2.0, mission_id="m-1", slot=1,
        neighbour_ids=("uav-2",), spacing_rad=SPEC.spacing_rad, control=CONTROL, t0_ns=STAMP + 2_000_000_000,
        time_scale=10.0, target_id="t-1",
    )  # fmt: skip
    fields.update(over)
    return Command(**fields)


SAMPLES: list[Message] = [
    state(),
    state(mission_id=None, slot=None, degraded=False, range_m=None, bearing_rad=None, mode="idle"),
    TargetState(target_id="t-1", seq=0, t_s=0.0, stamp_ns=STAMP, x_m=10.0, y_m=-5.0, vx_mps=3.0, vy_mps=0.0),
    assign(),
    Command(op="hold", command_id="0f8e2a7c-1b3d-4c5e-9f00-123456789abc", stamp_ns=STAMP, t_s=5.0),
    Command(op="start", command_id="C.2:x", stamp_ns=STAMP, t_s=0.0, mission_id="m-1", t0_ns=STAMP, time_scale=1.0),
    CommandReply(command_id="c-1", uav_id="uav-1", ok=True, reason="", stamp_ns=STAMP, t_s=1.0, mode="assigned"),
    CommandReply(
        command_id="c-2", uav_id="uav-1", ok=False, reason="not assigned", stamp_ns=STAMP, t_s=1.0, mode="idle"
    ),
    GcsEvent(
        type="uav.lost",
        mission_id="m-1",
        detail={"uav_id": "uav-3", "nested": {"a": [1, 2.5, None, "x"]}},
        stamp_ns=STAMP,
        t_s=3.0,
    ),
    GcsEvent(type="server.started", mission_id=None, detail={}, stamp_ns=STAMP, t_s=0.0),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: kind_of(type(m)))
def test_round_trip(msg: Message) -> None:
    data = encode(msg)
    limit = MAX_COMMAND_BYTES if isinstance(msg, Command) else DEFAULT_MAX_BYTES
    back = decode(data, type(msg), max_bytes=limit)
    assert back == msg
    assert type(back) is type(msg)
    obj = json.loads(data)
    assert list(obj)[:2] == ["kind", "v"]
    assert obj["v"] == (2 if isinstance(msg, Command) else 1)  # Command: v2, the per-UAV assign
    assert obj["kind"] == kind_of(type(msg))
    assert isinstance(obj["stamp_ns"], int)
    assert isinstance(obj["t_s"], float)


def test_every_type_is_covered_by_the_round_trip_samples() -> None:
    assert {type(m) for m in SAMPLES} == set(MESSAGE_TYPES)


def test_kinds() -> None:
    assert [kind_of(t) for t in MESSAGE_TYPES] == ["uav_state", "target_state", "command", "command_reply", "gcs_event"]


def test_encoding_is_application_json() -> None:
    assert str(ENCODING) == "application/json"


def test_state_json_fields_and_units_are_as_documented() -> None:
    obj = json.loads(encode(state()))
    assert obj == {
        "kind": "uav_state", "v": 1, "uav_id": "uav-1", "seq": 7, "t_s": 12.5, "stamp_ns": STAMP,
        "x_m": 300.0, "y_m": -1.25, "z_m": 120.0, "heading_rad": 1.5707963267948966, "airspeed_mps": 20.0,
        "turn_rate_radps": -0.0667, "vx_mps": 0.01, "vy_mps": 19.99, "mode": "tracking", "mission_id": "m-1",
        "slot": 2, "degraded": True, "estimate_x_mps": 0.5, "estimate_y_mps": -0.25, "range_m": 300.0,
        "bearing_rad": 0.0,
    }  # fmt: skip


def test_decode_accepts_bytearray_and_memoryview() -> None:
    data = encode(state())
    assert decode(bytearray(data), UavState) == state()
    assert decode(memoryview(data), UavState) == state()


def test_decode_accepts_integers_for_float_fields_and_third_party_spacing() -> None:
    text = json.dumps(json.loads(encode(state(x_m=300.0))) | {"x_m": 300}, indent=2)
    assert decode(text.encode(), UavState).x_m == 300.0


def test_assign_carries_the_per_uav_control_parameters() -> None:
    back = decode(encode(assign()), Command, max_bytes=MAX_COMMAND_BYTES)
    assert isinstance(back.control, ControlParams)
    assert back.control == CONTROL
    obj = json.loads(encode(assign()))
    assert "spec" not in obj
    assert obj["control"]["radius_m"] == SPEC.standoff_radius_m
    assert obj["control"]["n_uavs"] == 4 and obj["control"]["architecture"] == "ring"


def test_assign_size_does_not_grow_with_the_formation() -> None:
    big = SPEC.model_validate(
        SPEC.model_dump() | {"uavs": [{"id": f"u-{k}", "position_m": (500.0 + k, 10.0)} for k in range(2000)]}
    )
    small, large = encode(assign()), encode(assign(control=control_params(big), spacing_rad=big.spacing_rad))
    assert len(large) - len(small) <= 8  # only the digits of n_uavs and theta_d differ
    assert len(small) < 1200


def test_a_version_1_command_is_refused_with_the_version_named() -> None:
    old = json.loads(encode(assign())) | {"v": 1}
    with pytest.raises(DecodeError) as info:
        _decode_command(json.dumps(old).encode())
    assert info.value.reason == 'unsupported envelope version "v": 1 (expected 2)'
    hold = b'{"kind":"command","v":1,"op":"hold","command_id":"c","stamp_ns":1,"t_s":0}'
    with pytest.raises(DecodeError, match=r'unsupported envelope version "v": 1 \(expected 2\)'):
        _decode_command(hold)


# --- rejection classes ----------------------------------------------------------------------
GOOD = encode(state())
GOOD_OBJ: dict[str, Any] = json.loads(GOOD)


def _with(**changes: Any) -> bytes:
    obj = dict(GOOD_OBJ)
    for k, v in changes.items():
        if v is _DROP:
            del obj[k]
        else:
            obj[k] = v
    return json.dumps(obj).encode()


_DROP = object()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "not JSON"),
        (b"hello", "not JSON: JSON is malformed"),
        (GOOD[:-1], "not JSON"),
        (b"\xff\xfe{}", "not JSON"),
        (b"[1, 2]", "not a JSON object: Expected `object`, got `array`"),
        (b'"uav_state"', "not a JSON object: Expected `object`, got `str`"),
        (b"42", "not a JSON object"),
        (b"null", "not a JSON object"),
        (_with(v=_DROP), 'missing envelope version "v" (expected 1)'),
        (_with(v=2), 'unsupported envelope version "v": 2 (expected 1)'),
        (_with(v=0), 'unsupported envelope version "v": 0'),
        (_with(v="1"), 'unsupported envelope version "v": "1"'),
        (_with(v=True), 'unsupported envelope version "v": true'),
        (_with(v=1.0), 'unsupported envelope version "v": 1.0'),
        (_with(v=None), 'unsupported envelope version "v": null'),
        (_with(kind=_DROP), "missing \"kind\" (expected 'uav_state')"),
        (_with(kind="uav_status"), "unknown kind \"uav_status\" (expected 'uav_state')"),
        (_with(kind=3), "unknown kind 3"),
        (_with(kind="target_state"), "unexpected kind 'target_state' (expected 'uav_state')"),
        (_with(x_m=_DROP), "invalid uav_state: Object missing required field `x_m`"),
        (_with(extra=1), "invalid uav_state: Object contains unknown field `extra`"),
        (_with(x_m="300"), "invalid uav_state: Expected `float`, got `str` - at `$.x_m`"),
        (_with(seq=7.0), "Expected `int`, got `float` - at `$.seq`"),
        (_with(seq=True), "Expected `int`, got `bool` - at `$.seq`"),
        (_with(degraded=1), "Expected `bool`, got `int` - at `$.degraded`"),
        (_with(seq=-1), "Expected `int` >= 0 - at `$.seq`"),
        (_with(stamp_ns=-5), "at `$.stamp_ns`"),
        (_with(airspeed_mps=500.5), "Expected `float` <= 500.0 - at `$.airspeed_mps`"),
        (_with(airspeed_mps=-0.1), "Expected `float` >= 0.0 - at `$.airspeed_mps`"),
        (_with(turn_rate_radps=10.01), "Expected `float` <= 10.0 - at `$.turn_rate_radps`"),
        (_with(turn_rate_radps=-10.01), "Expected `float` >= -10.0 - at `$.turn_rate_radps`"),
        (_with(mode="flying"), "Invalid enum value 'flying' - at `$.mode`"),
        (_with(slot=-1), "at `$.slot`"),
        (_with(uav_id="UAV-1"), "Expected `str` matching regex"),
        (_with(uav_id="uav-1\n"), "at `$.uav_id`"),
        (_with(uav_id="uav/1"), "at `$.uav_id`"),
        (_with(mission_id="*"), "at `$.mission_id`"),
    ],
)
def test_rejection_reasons(payload: bytes, reason: str) -> None:
    with pytest.raises(DecodeError) as info:
        decode(payload, UavState)
    assert reason in info.value.reason
    assert str(info.value) == info.value.reason
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("literal", "reason"),
    [
        ("NaN", "not JSON: non-finite number NaN (JSON has no NaN or Infinity)"),
        ("Infinity", "non-finite number Infinity"),
        ("-Infinity", "non-finite number -Infinity"),
        ("1e999", "non-finite number (beyond float64 range) - at `$.x_m`"),
        ("-1e400", "non-finite number (beyond float64 range) - at `$.x_m`"),
    ],
)
def test_non_finite_numbers_are_rejected_on_decode(literal: str, reason: str) -> None:
    payload = GOOD.replace(b'"x_m":300.0', f'"x_m":{literal}'.encode())
    assert payload != GOOD
    with pytest.raises(DecodeError) as info:
        decode(payload, UavState)
    assert reason in info.value.reason


def test_python_json_dumps_nan_is_explained() -> None:
    payload = json.dumps(GOOD_OBJ | {"heading_rad": math.nan}).encode()  # Python writes NaN
    with pytest.raises(DecodeError, match="non-finite number NaN"):
        decode(payload, UavState)


@pytest.mark.parametrize("field", ["x_m", "heading_rad", "vx_mps", "t_s", "estimate_x_mps", "bearing_rad", "range_m"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_numbers_are_refused_on_encode(field: str, value: float) -> None:
    with pytest.raises(EncodeError) as info:
        encode(state(**{field: value}))
    assert info.value.reason == f"invalid uav_state: {field} is {value!r}: numbers must be finite"


def test_non_finite_optional_command_fields_are_refused_on_encode() -> None:
    # an optional float would otherwise travel as null: NaN must not silently become "absent"
    with pytest.raises(EncodeError, match="time_scale is nan: numbers must be finite"):
        encode(Command(op="start", command_id="c", stamp_ns=STAMP, t_s=0.0, t0_ns=STAMP, time_scale=math.nan))
    with pytest.raises(EncodeError, match="spacing_rad is inf: numbers must be finite"):
        encode(assign(spacing_rad=math.inf))


@pytest.mark.parametrize(
    ("over", "where"),
    [({"airspeed_mps": 501.0}, "airspeed_mps"), ({"seq": -1}, "seq"), ({"uav_id": "Bad"}, "uav_id")],
)
def test_out_of_range_is_refused_on_encode(over: dict[str, Any], where: str) -> None:
    with pytest.raises(EncodeError, match=rf"invalid uav_state: .* - at `\$\.{where}`"):
        encode(state(**over))


def test_boundaries_are_inclusive() -> None:
    for over in ({"airspeed_mps": 500.0}, {"airspeed_mps": 0.0}, {"turn_rate_radps": 10.0}, {"turn_rate_radps": -10.0}):
        assert decode(encode(state(**over)), UavState) == state(**over)
    assert decode(encode(state(heading_rad=-123.0)), UavState).heading_rad == -123.0  # any finite heading


def test_huge_payload_rejected_before_parsing() -> None:
    garbage = b"\xff" * (DEFAULT_MAX_BYTES + 1)  # parsing it would say "not JSON"
    with pytest.raises(DecodeError) as info:
        decode(garbage, UavState)
    assert info.value.reason == f"payload too large: {DEFAULT_MAX_BYTES + 1} bytes > limit {DEFAULT_MAX_BYTES}"


def test_size_limit_is_exact_and_configurable() -> None:
    padded = GOOD[:-1] + b" " * (DEFAULT_MAX_BYTES - len(GOOD)) + b"}"
    assert len(padded) == DEFAULT_MAX_BYTES
    assert decode(padded, UavState) == state()
    with pytest.raises(DecodeError, match=f"payload too large: {len(GOOD)} bytes > limit 100"):
        decode(GOOD, UavState, max_bytes=100)
    with pytest.raises(DecodeError, match="payload too large"):
        decode(memoryview(padded + b" "), UavState)


def test_deep_nesting_is_a_decode_error_not_a_crash() -> None:
    depth = 10_000
    detail = b'{"a":' * depth + b"1" + b"}" * depth
    payload = b'{"kind":"gcs_event","v":1,"type":"x","mission_id":null,"stamp_ns":1,"t_s":0.0,"detail":' + detail + b"}"
    assert len(payload) < DEFAULT_MAX_BYTES
    with pytest.raises(DecodeError, match="JSON nested too deeply"):
        decode(payload, GcsEvent)
    with pytest.raises(DecodeError, match="JSON nested too deeply"):
        decode(b'{"v":1,"kind":"gcs_event","detail":' + detail + b"}", UavState)  # the envelope probe
    with pytest.raises(DecodeError, match="not a JSON object"):
        decode(b"[" * 30_000 + b"]" * 30_000, GcsEvent)


def test_unknown_expected_type_is_a_programming_error() -> None:
    with pytest.raises(TypeError, match="not a protocol message type"):
        decode(GOOD, dict)  # type: ignore[type-var]
    with pytest.raises(TypeError, match="not a protocol message"):
        encode({"v": 1})  # type: ignore[arg-type]


# --- hypothesis: nothing but DecodeError, ever ---------------------------------------------
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=512))
def test_random_bytes_raise_only_decode_error(data: bytes) -> None:
    for t in MESSAGE_TYPES:
        with contextlib.suppress(DecodeError):
            decode(data, t)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted(GOOD_OBJ)), json_values, max_size=6))
def test_mutated_fields_raise_only_decode_error(changes: dict[str, Any]) -> None:
    payload = json.dumps(GOOD_OBJ | changes).encode()
    try:
        msg = decode(payload, UavState)
    except DecodeError:
        return
    assert encode(msg)  # anything accepted re-encodes


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=0, max_value=len(GOOD) - 1), st.binary(min_size=1, max_size=4))
def test_corrupted_payload_raises_only_decode_error(pos: int, junk: bytes) -> None:
    payload = GOOD[:pos] + junk + GOOD[pos + len(junk) :]
    with contextlib.suppress(DecodeError):
        decode(payload, UavState)


# --- Command ------------------------------------------------------------------------------
def _command_payload(**changes: Any) -> bytes:
    obj = json.loads(encode(assign()))
    for k, v in changes.items():
        if v is _DROP:
            del obj[k]
        else:
            obj[k] = v
    return json.dumps(obj).encode()


def _decode_command(payload: bytes) -> Command:
    return decode(payload, Command, max_bytes=MAX_COMMAND_BYTES)


def test_assign_without_required_fields_is_rejected_with_the_missing_names() -> None:
    with pytest.raises(ValueError, match=r"op 'assign' requires slot, control$"):
        assign(slot=None, control=None)
    with pytest.raises(DecodeError) as info:
        _decode_command(_command_payload(slot=_DROP, t0_ns=_DROP, target_id=_DROP))
    assert info.value.reason == "invalid command: op 'assign' requires slot, t0_ns, target_id"
    bare = b'{"kind":"command","v":2,"op":"assign","command_id":"c","stamp_ns":1,"t_s":0}'
    with pytest.raises(DecodeError, match="requires mission_id, slot, neighbour_ids, spacing_rad, control, t0_ns"):
        _decode_command(bare)


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"op": "fly"}, "Invalid enum value 'fly' - at `$.op`"),
        ({"slot": 4}, "slot 4 out of range for a formation of 4 UAVs"),
        ({"slot": -1}, "at `$.slot`"),
        ({"neighbour_ids": ["uav-2", "uav-2"]}, "neighbour_ids has duplicates"),
        ({"neighbour_ids": ["UAV"]}, "at `$.neighbour_ids[0]`"),
        ({"spacing_rad": 0.0}, "Expected `float` > 0.0 - at `$.spacing_rad`"),
        ({"spacing_rad": 6.3}, "Expected `float` <= 6.283185307179586 - at `$.spacing_rad`"),
        ({"time_scale": 0}, "at `$.time_scale`"),
        ({"time_scale": 1000.5}, "Expected `float` <= 1000.0 - at `$.time_scale`"),
        ({"t0_ns": -1}, "at `$.t0_ns`"),
        ({"command_id": ""}, "at `$.command_id`"),
        ({"control": 5}, "Expected `object | null`, got `int` - at `$.control`"),
        ({"control": {}}, "Object missing required field `architecture` - at `$.control`"),
        ({"spec": SPEC.model_dump(mode="json")}, "Object contains unknown field `spec`"),
    ],
)
def test_command_rejections(changes: dict[str, Any], reason: str) -> None:
    with pytest.raises(DecodeError) as info:
        _decode_command(_command_payload(**changes))
    assert reason in info.value.reason
    assert info.value.reason.startswith("invalid command: ")


def test_assign_with_invalid_control_names_the_field() -> None:
    control = msgspec.to_builtins(CONTROL) | {"radius_m": -3}
    with pytest.raises(DecodeError) as info:
        _decode_command(_command_payload(control=control))
    assert info.value.reason == "invalid command: Expected `float` > 0.0 - at `$.control.radius_m`"


def test_assign_with_infeasible_control_names_the_condition() -> None:
    control = msgspec.to_builtins(CONTROL) | {"nominal_mps": 29.0}
    with pytest.raises(DecodeError) as info:
        _decode_command(_command_payload(control=control))
    assert "nominal_airspeed_mps + airspeed_delta_max_mps <= airspeed_max_mps" in info.value.reason
    assert "34.0 > 30.0" in info.value.reason


def test_assign_spacing_full_circle_accepted() -> None:
    assert _decode_command(_command_payload(spacing_rad=2 * math.pi)).spacing_rad == 2 * math.pi


def test_large_assign_needs_the_command_limit() -> None:
    payload = encode(assign())
    with pytest.raises(DecodeError, match="payload too large"):
        decode(payload, Command, max_bytes=len(payload) - 1)
    assert decode(payload, Command, max_bytes=len(payload)) == assign()


@pytest.mark.parametrize("op", ["hold", "resume", "return", "release", "abort"])
def test_non_assign_ops_refuse_assignment_fields(op: str) -> None:
    Command(op=op, command_id="c", stamp_ns=STAMP, t_s=0.0, mission_id="m-1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=rf"slot, control only allowed with op 'assign', not '{op}'"):
        Command(op=op, command_id="c", stamp_ns=STAMP, t_s=0.0, slot=1, control=CONTROL)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=rf"t0_ns only allowed with op 'assign', not '{op}'"):
        Command(op=op, command_id="c", stamp_ns=STAMP, t_s=0.0, t0_ns=STAMP)  # type: ignore[arg-type]


def test_start_may_carry_the_clock_only() -> None:
    Command(op="start", command_id="c", stamp_ns=STAMP, t_s=0.0, t0_ns=STAMP, time_scale=2.0)
    with pytest.raises(ValueError, match="neighbour_ids only allowed with op 'assign', not 'start'"):
        Command(op="start", command_id="c", stamp_ns=STAMP, t_s=0.0, neighbour_ids=("uav-2",))


def test_command_control_must_be_the_struct() -> None:
    with pytest.raises(TypeError, match=r"control must be a protocol\.control\.ControlParams, got dict"):
        assign(control=msgspec.to_builtins(CONTROL))


# --- CommandReply, GcsEvent, TargetState ---------------------------------------------------
def test_reply_reason_rules() -> None:
    with pytest.raises(ValueError, match="reason must be empty when ok is true"):
        CommandReply(command_id="c", uav_id="uav-1", ok=True, reason="x", stamp_ns=1, t_s=0.0, mode="idle")
    with pytest.raises(ValueError, match="needs a non-empty reason"):
        CommandReply(command_id="c", uav_id="uav-1", ok=False, reason=" ", stamp_ns=1, t_s=0.0, mode="idle")
    payload = b'{"kind":"command_reply","v":1,"command_id":"c","uav_id":"uav-1","ok":false,"reason":"","stamp_ns":1,"t_s":0,"mode":"idle"}'  # noqa: E501
    with pytest.raises(DecodeError, match=r"invalid command_reply: a refusal \(ok false\) needs a non-empty reason"):
        decode(payload, CommandReply)


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_event_detail_must_be_finite(value: float) -> None:
    with pytest.raises(ValueError, match=r"detail\.a\[1\] is .*: numbers must be finite"):
        GcsEvent(type="x", mission_id=None, detail={"a": [1.0, value]}, stamp_ns=1, t_s=0.0)


def test_event_type_pattern() -> None:
    payload = json.dumps(json.loads(encode(SAMPLES[-1])) | {"type": "Not Valid"}).encode()
    with pytest.raises(DecodeError, match=r"at `\$\.type`"):
        decode(payload, GcsEvent)


def test_target_state_rejects_speed_beyond_bound() -> None:
    payload = json.dumps(json.loads(encode(SAMPLES[2])) | {"vx_mps": 1000.5}).encode()
    with pytest.raises(DecodeError, match=r"Expected `float` <= 1000.0 - at `\$\.vx_mps`"):
        decode(payload, TargetState)


def test_messages_are_immutable() -> None:
    with pytest.raises(AttributeError):
        state().x_m = 1.0  # type: ignore[misc]


def test_msgspec_is_the_engine() -> None:
    # the codec relies on msgspec refusing float64 overflow while parsing
    with pytest.raises(msgspec.ValidationError, match="Number out of range"):
        msgspec.json.decode(b"1e999", type=float)
