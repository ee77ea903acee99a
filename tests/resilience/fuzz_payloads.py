"""Hypothesis strategies of bad payloads for the fuzz tests (issue 13 item 7), and the classifiers
that tell a payload the receiver must refuse from one that is valid by chance.

:func:`bad_envelopes` starts from a valid message of docs/wire.md §3 (as a JSON object) and breaks
it the ways §2 and §4 list: random bytes, a truncated or byte-flipped encoding, a field with a value
of another JSON type (NaN, ±inf, huge integers included), a missing or an unknown field, another
envelope version or ``kind``, an overflowing number literal (``1e999``), a JSON value that is no
object, a payload over the decoder's limit. Every case is meant to be refused, but mutations can
land on a valid message (a new float where a float is due); the test decodes each payload itself
with the receiver's rules (:func:`refused`) and sends only those the receiver must refuse.

:func:`ws_frames` does the same for WebSocket client frames (docs/api.md, WebSocket): JSON objects
with a known or an unknown ``op`` and fields of any type, JSON values that are no object, text that
is no JSON, binary frames, and text over ``max_message_bytes``.
"""

from __future__ import annotations

import json
import string
from collections.abc import Callable
from typing import Any

from hypothesis import strategies as st

from protocol import DecodeError, decode

__all__ = ["JSON_VALUES", "WsFrame", "bad_envelopes", "key_checked", "refused", "token_chunks", "ws_frames"]

JSON_VALUES: st.SearchStrategy[Any] = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)  # json.dumps writes NaN / Infinity literals
    | st.text(max_size=16),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=10,
)
"""Any JSON value, NaN and ±inf literals and integers beyond float64 and int64 included."""

_LITERALS = ("NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1" + "0" * 400, "00", "+1", ".5")
"""Number literals JSON has not (or that overflow float64)."""


def _dumps(value: Any) -> bytes:
    return json.dumps(value).encode()


def _replace(valid: dict[str, Any], key: str, literal: str) -> bytes:
    marker = "\x00literal\x00"
    return json.dumps({**valid, key: marker}).replace(json.dumps(marker), literal).encode()


def bad_envelopes(valid: dict[str, Any], *, oversize_bytes: int) -> st.SearchStrategy[bytes]:
    """Payloads made from ``valid`` (a wire message as a JSON object) to be refused (module docstring);
    ``oversize_bytes``: the receiver's ``max_bytes`` (larger ones are made, up to 4x)."""
    text = _dumps(valid)
    fields = sorted(valid)
    n = len(text)
    return st.one_of(
        st.binary(max_size=512),
        st.integers(0, n - 1).map(lambda cut: text[:cut]),
        st.tuples(st.integers(0, n - 1), st.integers(0, 255)).map(
            lambda p: text[: p[0]] + bytes([p[1]]) + text[p[0] + 1 :]
        ),
        st.tuples(st.sampled_from(fields), JSON_VALUES).map(lambda kv: _dumps({**valid, kv[0]: kv[1]})),
        st.sampled_from(fields).map(lambda k: _dumps({f: v for f, v in valid.items() if f != k})),
        st.tuples(st.text(min_size=1, max_size=12).filter(lambda k: k not in valid), JSON_VALUES).map(
            lambda kv: _dumps({**valid, kv[0]: kv[1]})
        ),
        (st.integers(-3, 2**64) | st.sampled_from(["1", 1.0, True, None])).map(lambda v: _dumps({**valid, "v": v})),
        (st.text(max_size=20) | st.sampled_from(["uav_state", "target_state", "command", "gcs_event"])).map(
            lambda k: _dumps({**valid, "kind": k})
        ),
        st.tuples(st.sampled_from(fields), st.sampled_from(_LITERALS)).map(lambda p: _replace(valid, p[0], p[1])),
        JSON_VALUES.filter(lambda v: not isinstance(v, dict)).map(_dumps),
        st.integers(oversize_bytes, 4 * oversize_bytes).map(lambda size: _dumps({**valid, "pad": "x" * size})),
    )


def refused(payload: bytes, decoder: Callable[[bytes], object]) -> bool:
    """Whether the receiver must refuse ``payload``: ``decoder`` (the receiver's decode and checks)
    raises :class:`~protocol.DecodeError`."""
    try:
        decoder(payload)
    except DecodeError:
        return True
    return False


def key_checked(kind: type[Any], id_field: str, key_id: str, **decode_kwargs: Any) -> Callable[[bytes], object]:
    """A decoder of ``kind`` that also refuses a message whose ``id_field`` is not ``key_id`` (the
    id of the key it is published on), as the station and the agents do (docs/wire.md §8)."""

    def check(payload: bytes) -> object:
        msg = decode(payload, kind, **decode_kwargs)
        if getattr(msg, id_field) != key_id:
            raise DecodeError(f"{id_field} {getattr(msg, id_field)!r} does not match its key")
        return msg

    return check


def token_chunks() -> st.SearchStrategy[str]:
    """Last chunks of a liveliness key ``{prefix}/alive/uav/{chunk}``: mostly not ids (upper case,
    ``_ . ~ @``, non-ASCII, too long), never a wildcard or ``/`` (one chunk, no ``* $ ? #``)."""
    alphabet = string.ascii_letters + string.digits + "-_.~@!+=:é"
    return st.text(alphabet=alphabet, min_size=1, max_size=80)


WsFrame = str | bytes
"""A WebSocket client frame: text (``str``) or binary (``bytes``)."""


def ws_frames(mission_ids: list[str], *, max_message_bytes: int) -> st.SearchStrategy[WsFrame]:
    """Client frames for the hub (module docstring); ``mission_ids``: ids to subscribe to (known and not)."""
    ops = st.sampled_from(["subscribe", "unsubscribe", "ping", "subscribe_station", "unsubscribe_station"])
    some_id = st.sampled_from([*mission_ids, "m-none", "UPPER", "", "a" * 200, "m/1", "m-*"]) | st.text(max_size=70)
    channel = st.sampled_from(["state", "events", "metrics"])
    channels = st.lists(channel | st.sampled_from(["station", "", "STATE"]), max_size=4)
    rate = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-5, 10**30) | st.sampled_from([True, "10"])
    anything = st.fixed_dictionaries(
        {"op": ops | st.text(max_size=12) | JSON_VALUES},
        optional={
            "mission_id": some_id | JSON_VALUES,
            "channels": channels | JSON_VALUES,
            "max_rate_hz": rate,
            "extra": JSON_VALUES,
        },
    )
    real_id = st.sampled_from(mission_ids)
    near_valid = st.one_of(  # each op of docs/api.md as a client would send it, sometimes a little off
        st.just({"op": "ping"}),
        st.sampled_from([{"op": "subscribe_station"}, {"op": "unsubscribe_station"}]),
        st.fixed_dictionaries({"op": st.just("unsubscribe"), "mission_id": real_id | some_id}),
        st.fixed_dictionaries(
            {"op": st.just("subscribe"), "mission_id": real_id},
            optional={
                "channels": st.lists(channel, min_size=1, max_size=3, unique=True) | channels,
                "max_rate_hz": st.floats(0.1, 100.0) | rate,
            },
        ),
    )
    return st.one_of(
        near_valid.map(json.dumps),
        anything.map(json.dumps),
        JSON_VALUES.map(json.dumps),
        st.text(max_size=200),
        st.binary(max_size=200),
        st.integers(max_message_bytes + 1, 2 * max_message_bytes).map(
            lambda n: json.dumps({"op": "ping", "p": "x" * n})
        ),
    )
