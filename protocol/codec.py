"""JSON codec for the wire messages (DESIGN §4, docs/wire.md "Envelope").

``encode(msg) -> bytes`` writes compact UTF-8 JSON and refuses (``EncodeError``) a message
that :func:`decode` would reject, e.g. a NaN from a diverging controller. ``decode(data,
ExpectedType)`` returns the typed message or raises one exception type, :class:`DecodeError`
(a ``ValueError``), whose ``reason`` says what was wrong in one line:

* payload larger than ``max_bytes`` (checked before any parsing),
* not JSON / not a JSON object (``NaN`` and ``Infinity`` are not JSON and say so),
* missing or unsupported envelope version ``"v"`` (the version seen is reported),
* missing, unknown or unexpected ``"kind"``,
* missing, unknown or wrongly typed fields, out-of-range or non-finite numbers,
* nesting too deep for the parser.

Publish with encoding :data:`ENCODING` (``application/json``). The success path is one
pass over a small envelope struct plus one typed msgspec decode, then the ids' deferred patterns
against the ids already proven (:mod:`protocol.constraints`; ≈ 1.7 µs for a UavState, see
``bench/codec.py``); the diagnosis work happens only on failure.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any, Final, TypeVar

import msgspec
import zenoh

from protocol.constraints import checker_for, deferred_check_for
from protocol.messages import MESSAGE_TYPES, Message, kind_of, version_of

__all__ = [
    "DEFAULT_MAX_BYTES",
    "ENCODING",
    "MAX_COMMAND_BYTES",
    "DecodeError",
    "EncodeError",
    "decode",
    "encode",
]

DEFAULT_MAX_BYTES: Final = 64 * 1024
"""Largest payload :func:`decode` accepts by default (bytes)."""
MAX_COMMAND_BYTES: Final = 16 * 1024 * 1024
"""Limit for decoding a ``Command``. A v2 assign is about 1 KB whatever the formation's size
(its neighbour ids are the only list); the limit stays as it was for commands."""
ENCODING: Final = zenoh.Encoding.APPLICATION_JSON
"""The Zenoh encoding of every payload of this protocol."""

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class EncodeError(ValueError):
    """A message that violates the contract and so is not written; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class _EnvelopeProbe(msgspec.Struct):
    """Reads only ``v`` and ``kind``; every other field is skipped unparsed."""

    v: Any = msgspec.UNSET
    kind: Any = msgspec.UNSET


_PROBE: Final = msgspec.json.Decoder(_EnvelopeProbe)
_ENCODER: Final = msgspec.json.Encoder()
_DECODERS: Final[dict[type[Any], msgspec.json.Decoder[Any]]] = {t: msgspec.json.Decoder(t) for t in MESSAGE_TYPES}
_CHECKERS: Final = {t: c for t in MESSAGE_TYPES if (c := checker_for(t)) is not None}
"""The compiled field checks of the flat message types (:func:`encode`'s fast proof)."""
_DEFERRED: Final[dict[type[Any], Callable[[Any], str | None]]] = {
    t: d for t in MESSAGE_TYPES if (d := deferred_check_for(t)) is not None
}
"""The deferred-pattern checks of the types that have some (protocol.constraints): run on every
message :func:`decode` returns, and on what :func:`encode` proves by decoding."""
_KIND_OF: Final[dict[type[Any], str]] = {t: kind_of(t) for t in MESSAGE_TYPES}
_VERSION_OF: Final[dict[str, int]] = {kind_of(t): version_of(t) for t in MESSAGE_TYPES}
_KINDS: Final = frozenset(_KIND_OF.values())
_CANONICAL_PREFIX: Final[dict[type[Any], bytes]] = {
    t: b'{"kind":"' + _KIND_OF[t].encode() + b'","v":' + str(version_of(t)).encode() + b"," for t in MESSAGE_TYPES
}
"""How :func:`encode` opens every message of a type; payloads that start so take :func:`decode`'s one-parse path.
(A message without ``"v"`` or ``"kind"`` decodes into the type's defaults, so the envelope must be seen.)"""
_REASON_MAX_CHARS: Final = 300
_TOO_DEEP: Final = "JSON nested too deeply"


def encode(msg: Message) -> bytes:
    """The JSON bytes of ``msg``; raises :class:`EncodeError` if ``msg`` breaks the contract.

    Anything ``encode`` returns is accepted by :func:`decode`: a flat message's fields are checked
    against their constraints directly (:mod:`protocol.constraints`, ≈ 1 µs for a UavState); any
    other message, or one that check does not prove valid, is checked by decoding the output with
    the message's own decoder, which decides and gives the reason.
    """
    decoder = _DECODERS.get(type(msg))
    if decoder is None:
        raise TypeError(f"not a protocol message: {type(msg).__name__}")
    try:
        data = _ENCODER.encode(msg)
    except (TypeError, ValueError, NotImplementedError) as e:
        raise EncodeError(f"cannot encode {_KIND_OF[type(msg)]}: {e}") from None
    check = _CHECKERS.get(type(msg))
    if check is not None and check(msg):
        return data  # its fields proven valid one by one: decode accepts it (protocol.constraints)
    # msgspec writes NaN/inf as null, which an optional field would accept: look for them
    # whenever the output has a null (cheap substring test; states in flight usually have none).
    bad = _non_finite_field(msg) if b"null" in data else None
    if bad is None:
        try:
            decoder.decode(data)
        except (msgspec.ValidationError, msgspec.DecodeError) as e:
            bad = _non_finite_field(msg) or _short(str(e))
        else:
            deferred = _DEFERRED.get(type(msg))
            bad = deferred(msg) if deferred is not None else None
    if bad is not None:
        raise EncodeError(f"invalid {_KIND_OF[type(msg)]}: {bad}")
    return data


def decode(
    data: bytes | bytearray | memoryview,
    expected_type: type[M],
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> M:
    """Parse ``data`` as a message of ``expected_type`` or raise :class:`DecodeError`.

    ``data`` is the raw payload (``sample.payload.to_bytes()``); its size is checked against
    ``max_bytes`` before anything is parsed.
    """
    decoder = _DECODERS.get(expected_type)
    if decoder is None:
        raise TypeError(f"not a protocol message type: {expected_type!r}")
    size = len(data) if type(data) is bytes else memoryview(data).nbytes
    if size > max_bytes:
        raise DecodeError(f"payload too large: {size} bytes > limit {max_bytes}")
    if data[: len(prefix := _CANONICAL_PREFIX[expected_type])] == prefix:
        # fast path: the envelope opens the object as our encoder writes it ({"kind":...,"v":1,),
        # so one parse validates everything (the tag and v are checked by the type itself)
        try:
            msg: M = decoder.decode(data)
        except (msgspec.ValidationError, msgspec.DecodeError, RecursionError):
            pass  # parsed again below, to say why
        else:
            deferred = _DEFERRED.get(expected_type)
            if deferred is None or deferred(msg) is None:
                return msg
            return _deferred_checked(msg, expected_type)  # raises, saying why
    try:
        probe = _PROBE.decode(data)
    except msgspec.ValidationError as e:
        raise DecodeError(f"not a JSON object: {_short(str(e))}") from None
    except msgspec.DecodeError as e:
        raise DecodeError(_not_json_reason(data, e)) from None
    except RecursionError:
        raise DecodeError(_TOO_DEEP) from None
    expected_kind = _KIND_OF[expected_type]
    _check_envelope(probe, expected_kind)
    try:
        msg = decoder.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as e:
        raise DecodeError(f"invalid {expected_kind}: {_field_reason(str(e))}") from None
    except RecursionError:
        raise DecodeError(f"invalid {expected_kind}: {_TOO_DEEP}") from None
    return _deferred_checked(msg, expected_type)


def _deferred_checked(msg: M, expected_type: type[M]) -> M:
    """``msg`` once its deferred patterns hold (protocol.constraints), else :class:`DecodeError`."""
    deferred = _DEFERRED.get(expected_type)
    if deferred is not None and (bad := deferred(msg)) is not None:
        raise DecodeError(f"invalid {_KIND_OF[expected_type]}: {bad}")
    return msg


def _check_envelope(probe: _EnvelopeProbe, expected_kind: str) -> None:
    v, version = probe.v, _VERSION_OF[expected_kind]
    if v is msgspec.UNSET:
        raise DecodeError(f'missing envelope version "v" (expected {version})')
    if type(v) is not int or v != version:
        raise DecodeError(f'unsupported envelope version "v": {_json_text(v)} (expected {version})')
    kind = probe.kind
    if kind is msgspec.UNSET:
        raise DecodeError(f'missing "kind" (expected {expected_kind!r})')
    if kind != expected_kind:
        if isinstance(kind, str) and kind in _KINDS:
            raise DecodeError(f"unexpected kind {kind!r} (expected {expected_kind!r})")
        raise DecodeError(f"unknown kind {_json_text(kind)} (expected {expected_kind!r})")


class _NonFiniteLiteralError(Exception):
    def __init__(self, token: str) -> None:
        super().__init__(token)
        self.token = token


def _raise_non_finite(token: str) -> None:
    raise _NonFiniteLiteralError(token)


def _not_json_reason(data: bytes | bytearray | memoryview, error: msgspec.DecodeError) -> str:
    """Failure path only: tell NaN/Infinity literals (Python's json.dumps default) apart."""
    try:
        json.loads(bytes(data), parse_constant=_raise_non_finite)
    except _NonFiniteLiteralError as nf:
        return f"not JSON: non-finite number {nf.token} (JSON has no NaN or Infinity)"
    except (ValueError, RecursionError):
        pass
    return f"not JSON: {_short(str(error))}"


def _field_reason(text: str) -> str:
    if text.startswith("Number out of range"):
        # msgspec's message for a literal beyond float64 (1e999 would be inf).
        return "non-finite number (beyond float64 range)" + text.removeprefix("Number out of range")
    return _short(text)


def _non_finite_field(msg: Message) -> str | None:
    for name in msg.__struct_fields__:
        value = getattr(msg, name)
        if isinstance(value, float) and not math.isfinite(value):
            return f"{name} is {value!r}: numbers must be finite"
    return None


def _short(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= _REASON_MAX_CHARS else text[: _REASON_MAX_CHARS - 1] + "…"


def _json_text(value: Any) -> str:
    """A decoded JSON value shown as JSON (``true``, ``"2"``), shortened."""
    return _short(msgspec.json.encode(value).decode())
