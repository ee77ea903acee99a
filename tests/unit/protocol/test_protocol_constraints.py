"""The compiled field check of flat messages (protocol.constraints) against the decoder it stands in for."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import codec
from protocol.codec import EncodeError, decode, encode
from protocol.constraints import checker_for
from protocol.messages import MESSAGE_TYPES, Command, CommandReply, GcsEvent, TargetState, UavState
from tests.unit.protocol.test_protocol_codec import state

GOOD: dict[str, Any] = {k: v for k, v in msgspec.structs.asdict(state()).items() if k != "v"}
"""A valid state's fields (test_protocol_codec's)."""
CHECK = checker_for(UavState)
assert CHECK is not None


def decodes(msg: msgspec.Struct) -> bool:
    """What the check must never contradict: the raw encoding is accepted by the decoder, and no
    float is NaN or infinite (encode's own rule: an optional one would travel as null)."""
    if any(isinstance(v, float) and not math.isfinite(v) for v in msgspec.structs.astuple(msg)):
        return False
    try:
        data = msgspec.json.encode(msg)
    except (TypeError, ValueError, OverflowError):
        return False
    try:
        decode(data, type(msg))
    except ValueError:
        return False
    return True


def test_flat_messages_get_a_checker_and_the_others_none() -> None:
    assert set(codec._CHECKERS) == {UavState, TargetState}
    for t in (Command, GcsEvent):  # nested structs, dicts, lists
        assert checker_for(t) is None
    assert checker_for(CommandReply) is None  # its __post_init__ rules are decode's alone
    assert set(codec._CHECKERS) <= set(MESSAGE_TYPES)


def test_a_valid_state_is_proven_and_encoded_as_before() -> None:
    s = UavState(**GOOD)
    assert CHECK(s) is True
    assert encode(s) == msgspec.json.encode(s)
    assert decode(encode(s), UavState) == s
    idle = UavState(**{**GOOD, "mission_id": None, "slot": None, "range_m": None, "bearing_rad": None})
    assert CHECK(idle) is True


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("x_m", math.nan), ("x_m", math.inf), ("range_m", -math.inf), ("bearing_rad", math.nan),
        ("airspeed_mps", 500.0000001), ("airspeed_mps", -0.0000001), ("turn_rate_radps", 10.5),
        ("seq", -1), ("seq", 2**63), ("seq", 1.0), ("seq", True), ("slot", 100_001), ("slot", False),
        ("x_m", True), ("x_m", "1.0"), ("x_m", 10**9), ("x_m", np.float64(1.0)), ("degraded", 1),
        ("uav_id", "Bad"), ("uav_id", "a" * 64), ("uav_id", ""), ("mission_id", "m 1"), ("mission_id", 7),
        ("mode", "flying"), ("mode", None), ("v", 2), ("v", True), ("t_s", 1e12 + 1e3), ("stamp_ns", -5),
    ],
)  # fmt: skip
def test_what_decode_refuses_is_never_proven(field: str, value: Any) -> None:
    s = UavState(**{**GOOD, field: value})  # a Struct does not validate on construction
    assert not decodes(s)
    assert CHECK(s) is False
    with pytest.raises(EncodeError):
        encode(s)


def test_an_int_stands_for_a_float_as_json_allows_and_bounds_are_inclusive() -> None:
    for over in ({"x_m": 5}, {"airspeed_mps": 500.0}, {"airspeed_mps": 0}, {"turn_rate_radps": -10.0}, {"seq": 0}):
        s = UavState(**{**GOOD, **over})
        assert CHECK(s) is True and decodes(s)


def test_error_reasons_stay_the_decoders() -> None:
    with pytest.raises(EncodeError) as info:
        encode(UavState(**{**GOOD, "x_m": math.nan}))
    assert info.value.reason == "invalid uav_state: x_m is nan: numbers must be finite"
    with pytest.raises(EncodeError, match=r"invalid uav_state: .* - at `\$\.airspeed_mps`"):
        encode(UavState(**{**GOOD, "airspeed_mps": 501.0}))


def test_proven_strings_are_remembered_within_a_bound() -> None:
    for i in range(5000):  # more than the bound: the memory is cleared, never grows past it
        assert CHECK(UavState(**{**GOOD, "uav_id": f"uav-{i}"})) is True
    assert CHECK(UavState(**{**GOOD, "uav_id": "UAV-1"})) is False  # never proven, so never remembered


class Synthetic(msgspec.Struct, frozen=True):
    a: Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)]
    b: float  # no bounds: only finiteness
    c: int  # no bounds: what a JSON decoder reads as an integer
    d: Annotated[str, msgspec.Meta(min_length=2, max_length=3)] | None = None
    e: Literal[1, 2] = 1


SYNTH = checker_for(Synthetic)


def test_open_bounds_unbounded_numbers_lengths_and_literals() -> None:
    assert SYNTH is not None
    assert SYNTH(Synthetic(a=0.5, b=-1e300, c=-(2**63), d="ab", e=2)) is True
    for bad in (
        Synthetic(a=0.0, b=1.0, c=1), Synthetic(a=1.0, b=1.0, c=1), Synthetic(a=0.5, b=math.inf, c=1),
        Synthetic(a=0.5, b=math.nan, c=1), Synthetic(a=0.5, b=1.0, c=2**64), Synthetic(a=0.5, b=1.0, c=1, d="a"),
        Synthetic(a=0.5, b=1.0, c=1, d="abcd"), Synthetic(a=0.5, b=1.0, c=1, e=3),
    ):  # fmt: skip
        assert SYNTH(bad) is False


def test_unsupported_fields_give_no_checker() -> None:
    class Listy(msgspec.Struct):
        xs: list[int]

    class Step(msgspec.Struct):
        x: Annotated[int, msgspec.Meta(multiple_of=2)]

    class Either(msgspec.Struct):
        x: int | str

    class Mixed(msgspec.Struct):
        x: Literal[1, "a"]

    for t in (Listy, Step, Either, Mixed):
        assert checker_for(t) is None


_ODD = st.sampled_from([math.nan, math.inf, -math.inf, True, False, None, "x", 2**63, -(2**63) - 1, 10**30, -0.0, 0])
_NUM = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70), _ODD)
_TXT = st.one_of(st.from_regex(r"\A[a-z0-9][a-z0-9-]{0,62}\Z"), st.text(max_size=70), _ODD)
_STATE_FIELDS = {
    name: (_TXT if name in ("uav_id", "mission_id", "mode") else _NUM) for name in GOOD if name != "degraded"
}


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.fixed_dictionaries({}, optional={**_STATE_FIELDS, "degraded": st.one_of(st.booleans(), _ODD)}))
def test_the_check_never_proves_what_decode_refuses(over: dict[str, Any]) -> None:
    s = UavState(**{**GOOD, **over})
    if CHECK(s):
        assert decodes(s), over
        assert decode(encode(s), UavState) == s
    elif decodes(s):
        # not proven but valid: encode still writes it, through the decoding check
        assert decode(encode(s), UavState) == s


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(-1e8, 1e8), y=st.floats(-1e8, 1e8), heading=st.floats(-1e9, 1e9), speed=st.floats(0.0, 500.0),
    rate=st.floats(-10.0, 10.0), seq=st.integers(0, 2**63 - 1), uid=st.from_regex(r"\A[a-z0-9][a-z0-9-]{0,62}\Z"),
)  # fmt: skip
def test_every_valid_state_takes_the_fast_proof(
    x: float, y: float, heading: float, speed: float, rate: float, seq: int, uid: str
) -> None:
    s = UavState(**{**GOOD, "x_m": x, "y_m": y, "heading_rad": heading, "airspeed_mps": speed,
                    "turn_rate_radps": rate, "seq": seq, "uav_id": uid})  # fmt: skip
    assert CHECK(s) is True
    assert decode(encode(s), UavState) == s
