"""Deferred id patterns (protocol.constraints "Deferred patterns"): a UavState's ids are checked after
msgspec decodes it, on every path that decodes one — protocol.codec.decode's one-parse path and its
diagnosing path, encode's proof, and the station's relay reader — with msgspec's own words."""

from __future__ import annotations

import io
import json
import struct
from typing import Annotated

import msgspec
import pytest

from protocol import constraints
from protocol.codec import DecodeError, EncodeError, decode, encode
from protocol.constraints import deferred_check_for, deferred_pattern
from protocol.messages import Command, TargetState, UavState
from server.ingest.relay import RelayError, read_frames
from tests.unit.protocol.test_protocol_codec import state

PATTERN = r"^[a-z0-9][a-z0-9-]{0,62}\Z"
BAD_IDS = ["UAV-1", "uav-1\n", "-uav", "uav_1", "uav 1", "é"]


def _reordered(data: bytes) -> bytes:
    """The same object with its keys in another order: decode's diagnosing path, not the one-parse one."""
    return json.dumps(dict(reversed(json.loads(data).items()))).encode()


@pytest.mark.parametrize("field", ["uav_id", "mission_id"])
@pytest.mark.parametrize("bad", BAD_IDS)
@pytest.mark.parametrize("path", ["one-parse", "diagnosing"])
def test_decode_refuses_an_id_off_the_pattern_on_both_paths(field: str, bad: str, path: str) -> None:
    good = encode(state())
    data = good.replace(b'"uav-1"' if field == "uav_id" else b'"m-1"', json.dumps(bad).encode(), 1)
    assert data != good
    data = _reordered(data) if path == "diagnosing" else data
    with pytest.raises(DecodeError) as info:
        decode(data, UavState)
    assert info.value.reason == f"invalid uav_state: Expected `str` matching regex {PATTERN!r} - at `$.{field}`"
    # the good one still decodes, on either path, after the refusal (nothing bad was remembered)
    assert decode(_reordered(good) if path == "diagnosing" else good, UavState) == state()


def test_lengths_stay_with_msgspec_and_no_mission_is_fine() -> None:
    with pytest.raises(DecodeError, match=r"length >= 1 - at `\$.uav_id`"):
        decode(encode(state()).replace(b'"uav-1"', b'""'), UavState)
    with pytest.raises(DecodeError, match=r"length <= 63 - at `\$.mission_id`"):
        decode(encode(state()).replace(b'"m-1"', b'"' + b"m" * 64 + b'"'), UavState)
    idle = state(mission_id=None, slot=None)
    assert decode(encode(idle), UavState) == idle


@pytest.mark.parametrize("bad", BAD_IDS)
def test_encode_never_writes_an_id_off_the_pattern(bad: str) -> None:
    for field in ("uav_id", "mission_id"):
        with pytest.raises(EncodeError, match=rf"at `\$.{field}`"):
            encode(state(**{field: bad}))


def test_the_schema_still_states_the_pattern() -> None:
    (_, components) = msgspec.json.schema_components([UavState])
    props = components["UavState"]["properties"]
    assert props["uav_id"]["pattern"] == PATTERN
    assert {"pattern": PATTERN, "type": "string", "minLength": 1, "maxLength": 63} in props["mission_id"]["anyOf"]


def test_the_relay_reader_refuses_a_state_whose_id_is_off_the_pattern() -> None:
    frame = msgspec.msgpack.encode([state(), state(uav_id="UAV-2")])
    got: list[list[UavState]] = []
    with pytest.raises(RelayError, match=r"matching regex .* - at `\$.uav_id`"):
        read_frames(io.BytesIO(struct.pack("<I", len(frame)) + frame), got.append)
    assert got == []
    ok = msgspec.msgpack.encode([state(), state(uav_id="uav-2")])
    assert read_frames(io.BytesIO(struct.pack("<I", len(ok)) + ok), got.append) == 1
    assert [s.uav_id for s in got[0]] == ["uav-1", "uav-2"]


def test_proven_ids_are_remembered_within_a_bound(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(constraints, "_DEFERRED_PROVEN_MAX", 100)
    check = deferred_check_for(UavState)
    assert check is not None
    for i in range(250):  # past the bound: the memory is cleared and refilled, every id still judged
        assert check(state(uav_id=f"uav-{i}")) is None
    assert check(state(uav_id="UAV-1")) is not None
    proven = [v for k, v in check.__globals__.items() if k.startswith("_s")]
    assert proven and all(len(p) <= 100 for p in proven) and "UAV-1" not in set().union(*proven)


class _Synthetic(msgspec.Struct):
    a: Annotated[str, deferred_pattern(r"^x+\Z", min_length=1, max_length=5)]
    b: Annotated[str, deferred_pattern(r"^y\Z", min_length=1, max_length=1)] | None = None
    c: int = 0


def test_only_types_with_a_deferred_field_get_a_check_and_it_names_the_first_failing() -> None:
    assert deferred_check_for(TargetState) is None and deferred_check_for(Command) is None
    check = deferred_check_for(_Synthetic)
    assert check is not None
    assert check(_Synthetic(a="xx")) is None and check(_Synthetic(a="x", b="y")) is None
    assert check(_Synthetic(a="xa", b="z")) == "Expected `str` matching regex '^x+\\\\Z' - at `$.a`"
    assert check(_Synthetic(a="x", b="z")) == "Expected `str` matching regex '^y\\\\Z' - at `$.b`"
