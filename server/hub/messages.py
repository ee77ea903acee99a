"""The WebSocket wire format (DESIGN §5 **contract**): parse what clients send, build what the hub sends.

Every message is one JSON object (a text frame) with an ``"op"``.

Client → server:

- ``{"op": "subscribe", "mission_id": ID, "channels": ["state", "events"], "max_rate_hz": 10}`` —
  ``channels`` a non-empty subset of :data:`CHANNELS` (all three when omitted), ``max_rate_hz``
  frames per second, finite and > 0 (the hub's maximum when omitted; larger values are clamped);
- ``{"op": "unsubscribe", "mission_id": ID}``;
- ``{"op": "ping"}`` — answered with ``{"op": "pong"}``; since the hub handles a client's messages
  in order, a pong also tells the client that everything it sent before was applied.

Server → client: ``server_info`` (first, once), ``subscribed``, ``state``, ``event``, ``metrics``,
``dropped``, ``error``, ``pong`` — built by the functions below so their keys live in one place.

:func:`parse_client_message` is strict: unknown ops and unknown fields are refused with a
:class:`ProtocolError` whose message is the ``detail`` sent back to the client. :func:`encode`
writes standard JSON (non-finite floats become ``null``, which browsers can parse).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec

from protocol import validate_id

__all__ = [
    "CHANNELS",
    "ClientMessage",
    "Ping",
    "ProtocolError",
    "Subscribe",
    "Unsubscribe",
    "dropped",
    "encode",
    "error",
    "event_frame",
    "metrics_frame",
    "parse_client_message",
    "pong",
    "server_info",
    "state_frame",
    "subscribed",
]

CHANNELS: tuple[str, ...] = ("state", "events", "metrics")
"""The channels a client may subscribe to, in their canonical order."""

_FIELDS: dict[str, frozenset[str]] = {
    "subscribe": frozenset({"op", "mission_id", "channels", "max_rate_hz"}),
    "unsubscribe": frozenset({"op", "mission_id"}),
    "ping": frozenset({"op"}),
}


_MAX_ECHO = 100  # never echo more of a client's string than this in an error detail


class ProtocolError(ValueError):
    """A client message the hub refuses; ``str(error)`` is the ``detail`` sent back."""


@dataclass(frozen=True, slots=True)
class Subscribe:
    """Subscribe to ``channels`` of ``mission_id`` at ``max_rate_hz`` (None: the hub's maximum)."""

    mission_id: str
    channels: tuple[str, ...]
    max_rate_hz: float | None


@dataclass(frozen=True, slots=True)
class Unsubscribe:
    """Stop every channel of ``mission_id``."""

    mission_id: str


@dataclass(frozen=True, slots=True)
class Ping:
    """Ask for a ``pong``."""


ClientMessage = Subscribe | Unsubscribe | Ping


def parse_client_message(text: str) -> ClientMessage:
    """One client text frame as a typed message; ProtocolError naming the first problem."""
    try:
        raw = json.loads(text)
    except (ValueError, RecursionError):
        raise ProtocolError("message is not valid JSON") from None
    if not isinstance(raw, dict):
        raise ProtocolError(f"message must be a JSON object, got {_json_type(raw)}")
    op = raw.get("op")
    if not isinstance(op, str):
        raise ProtocolError("message needs an 'op' string")
    allowed = _FIELDS.get(op)
    if allowed is None:
        raise ProtocolError(f"unknown op {op[:_MAX_ECHO]!r} (expected one of {', '.join(sorted(_FIELDS))})")
    unknown = sorted(str(k) for k in raw if k not in allowed)
    if unknown:
        raise ProtocolError(f"unknown field {unknown[0][:_MAX_ECHO]!r} for op {op!r}")
    if op == "ping":
        return Ping()
    mission_id = _mission_id(raw)
    if op == "unsubscribe":
        return Unsubscribe(mission_id)
    return Subscribe(mission_id, _channels(raw.get("channels", list(CHANNELS))), _rate(raw))


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    return "an object"


def _mission_id(raw: Mapping[str, Any]) -> str:
    value = raw.get("mission_id")
    if not isinstance(value, str):
        got = "nothing" if "mission_id" not in raw else _json_type(value)
        raise ProtocolError(f"mission_id must be a string, got {got}")
    if len(value) > _MAX_ECHO:
        raise ProtocolError(f"mission id is {len(value)} characters long, far too long for an id")
    try:
        return validate_id(value, what="mission id")
    except ValueError as e:
        raise ProtocolError(str(e)) from None


def _channels(value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise ProtocolError(f"channels must be a non-empty array, a subset of {list(CHANNELS)}")
    for channel in value:
        if channel not in CHANNELS:
            shown = repr(channel[:_MAX_ECHO]) if isinstance(channel, str) else _json_type(channel)
            raise ProtocolError(f"unknown channel {shown} (expected a subset of {list(CHANNELS)})")
    return tuple(c for c in CHANNELS if c in value)


def _rate(raw: Mapping[str, Any]) -> float | None:
    if "max_rate_hz" not in raw:
        return None
    value = raw["max_rate_hz"]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(f"max_rate_hz must be a number, got {_json_type(value)}")
    rate = float(value)
    if not (math.isfinite(rate) and rate > 0.0):
        raise ProtocolError(f"max_rate_hz must be a finite number > 0, got {rate}")
    return rate


def encode(message: Mapping[str, Any]) -> str:
    """``message`` as compact standard JSON; NaN and ±inf (not JSON) become ``null``.

    msgspec (about 7x faster than the standard library on state frames); wire messages
    (msgspec Structs such as :class:`protocol.UavState`) are encoded as they are on the wire,
    ``kind`` and ``v`` included."""
    try:
        return _ENCODER.encode(message).decode()
    except (TypeError, msgspec.EncodeError):
        return json.dumps(_finite_or_none(message), separators=(",", ":"), allow_nan=False, default=_fallback)


def _enc_hook(value: Any) -> Any:
    if isinstance(value, Mapping):
        return dict(value)
    raise TypeError(f"cannot encode {type(value).__name__}")


def _fallback(value: Any) -> Any:
    if isinstance(value, msgspec.Struct):
        return msgspec.to_builtins(value)
    raise TypeError(f"cannot encode {type(value).__name__}")


_ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def server_info(version: str, *, max_rate_hz: float, queue_size: int, max_message_bytes: int) -> dict[str, Any]:
    """The first message of every connection: the server version and the hub's limits."""
    return {
        "op": "server_info",
        "version": version,
        "capabilities": {
            "channels": list(CHANNELS),
            "max_rate_hz": max_rate_hz,
            "queue_size": queue_size,
            "max_message_bytes": max_message_bytes,
        },
    }


def subscribed(mission_id: str, channels: Sequence[str], max_rate_hz: float) -> dict[str, Any]:
    """Ack of a subscribe, with the channels and the effective (clamped) rate in frames per second."""
    return {"op": "subscribed", "mission_id": mission_id, "channels": list(channels), "max_rate_hz": max_rate_hz}


def state_frame(mission_id: str, samples: Sequence[Mapping[str, Any] | msgspec.Struct]) -> dict[str, Any]:
    """The newest UAV state per UAV (``uav_id``, ``t_s``, ``x_m``, ``y_m``, ``heading_rad``, ... in ENU metres)."""
    return {"op": "state", "mission_id": mission_id, "samples": list(samples)}


def event_frame(mission_id: str, event: Mapping[str, Any]) -> dict[str, Any]:
    """One mission event, never coalesced."""
    return {"op": "event", "mission_id": mission_id, "event": event}


def metrics_frame(mission_id: str, metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The latest mission metrics."""
    return {"op": "metrics", "mission_id": mission_id, "metrics": metrics}


def dropped(count: int) -> dict[str, Any]:
    """``count`` messages were dropped (oldest first) since the previous notice."""
    return {"op": "dropped", "count": count}


def error(detail: str) -> dict[str, Any]:
    """A refused client message; the connection stays open."""
    return {"op": "error", "detail": detail}


def pong() -> dict[str, Any]:
    """The answer to a ping."""
    return {"op": "pong"}
