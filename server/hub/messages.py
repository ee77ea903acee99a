"""The WebSocket wire format (DESIGN §5 **contract**): parse what clients send, build what the hub sends.

Every message is one JSON object (a text frame) with an ``"op"``.

Client → server:

- ``{"op": "subscribe", "mission_id": ID, "channels": ["state", "events"], "max_rate_hz": 10}`` —
  ``channels`` a non-empty subset of :data:`CHANNELS` (all three when omitted), ``max_rate_hz``
  frames per second, finite and > 0 (the hub's maximum when omitted; larger values are clamped);
- ``{"op": "unsubscribe", "mission_id": ID}``;
- ``{"op": "ping"}`` — answered with ``{"op": "pong", "session_id": ..., "server_time_ns": ...}``;
  since the hub handles a client's messages in order, a pong also tells the client that
  everything it sent before was applied;
- ``{"op": "subscribe_station"}`` / ``{"op": "unsubscribe_station"}`` — the station channel:
  every mission's lifecycle events and the ``uav.*`` events of UAVs in no mission, as
  ``station_event`` frames (the fleet view without polling).

Server → client: ``server_info`` (first, once), ``subscribed``, ``state``, ``event``, ``metrics``,
``station_event``, ``dropped``, ``error``, ``pong`` — built by the functions below so their keys
live in one place.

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

from protocol import UavState, validate_id
from server.hub.frame_text import FrameText

__all__ = [
    "CHANNELS",
    "ClientMessage",
    "Ping",
    "ProtocolError",
    "StationSubscription",
    "Subscribe",
    "Unsubscribe",
    "dropped",
    "dropped_notice",
    "encode",
    "error",
    "event_frame",
    "metrics_frame",
    "parse_client_message",
    "pong",
    "server_info",
    "state_frame",
    "station_event_frame",
    "station_subscribed",
    "subscribed",
]

CHANNELS: tuple[str, ...] = ("state", "events", "metrics")
"""The channels a client may subscribe to, in their canonical order."""

_FIELDS: dict[str, frozenset[str]] = {
    "subscribe": frozenset({"op", "mission_id", "channels", "max_rate_hz"}),
    "unsubscribe": frozenset({"op", "mission_id"}),
    "ping": frozenset({"op"}),
    "subscribe_station": frozenset({"op"}),
    "unsubscribe_station": frozenset({"op"}),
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


@dataclass(frozen=True, slots=True)
class StationSubscription:
    """Start (``on``) or stop the station channel."""

    on: bool


ClientMessage = Subscribe | Unsubscribe | Ping | StationSubscription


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
    if op in ("subscribe_station", "unsubscribe_station"):
        return StationSubscription(on=op == "subscribe_station")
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


def encode(message: Mapping[str, Any], *, shared: bool = False) -> str:
    """``message`` as compact standard JSON; NaN and ±inf (not JSON) become ``null``.

    msgspec (about 7x faster than the standard library on state frames); wire messages
    (msgspec Structs such as :class:`protocol.UavState`) are encoded as they are on the wire,
    ``kind`` and ``v`` included. ``shared``: a ``state`` frame that other clients send too: a frame
    of the very same (frozen UavState) samples is encoded once for all of them
    (:class:`server.hub.frame_text.FrameText`; for one client alone that bookkeeping costs more than
    it saves). The text is the same either way."""
    samples = message.get("samples") if shared and message.get("op") == "state" and len(message) == 3 else None
    if type(samples) is list:
        mission_id = message.get("mission_id")
        try:
            if type(mission_id) is str:
                return _FRAMES.text(mission_id, samples, lambda: _ENCODER.encode(message).decode())
        except (TypeError, msgspec.EncodeError):
            pass  # said the usual way below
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


_IMMUTABLE_SAMPLES: frozenset[type] = frozenset({UavState})
"""Sample types whose text is remembered by identity: frozen, so an object's text never changes."""


def _immutable(samples: Sequence[Any]) -> bool:
    return set(map(type, samples)) <= _IMMUTABLE_SAMPLES


_FRAMES = FrameText(remember=_immutable)
"""The text of the last few state frames of frozen samples (:mod:`server.hub.frame_text`)."""


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def server_info(
    version: str,
    *,
    max_rate_hz: float,
    queue_size: int,
    max_message_bytes: int,
    role: str | None,
    session_id: str,
    server_time_ns: int,
) -> dict[str, Any]:
    """The first message of every connection: the server version, the hub's limits, the client's
    ``role`` (viewer, operator, admin; None when unknown), the server's ``session_id`` (new at each
    start: tells a reconnect from a restarted server) and its wall clock ``server_time_ns`` (UNIX ns)."""
    return {
        "op": "server_info",
        "version": version,
        "capabilities": {
            "channels": list(CHANNELS),
            "max_rate_hz": max_rate_hz,
            "queue_size": queue_size,
            "max_message_bytes": max_message_bytes,
            "station": True,
        },
        "role": role,
        "session_id": session_id,
        "server_time_ns": server_time_ns,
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


def dropped_notice(drops: Mapping[tuple[str, str | None], int]) -> dict[str, Any]:
    """The ``dropped`` notice for ``(op, mission_id) -> count``: ``count`` (all of them, as
    :func:`dropped`), ``kinds`` (count per op: ``state``, ``metrics``, ``event``, ``pong`` ...) and
    ``missions`` (per mission, count per op; replies and station events belong to none)."""
    out = dropped(sum(drops.values()))
    kinds: dict[str, int] = {}
    missions: dict[str, dict[str, int]] = {}
    for (op, mission_id), n in sorted(drops.items(), key=lambda kv: (kv[0][0], kv[0][1] or "")):
        kinds[op] = kinds.get(op, 0) + n
        if mission_id is not None:
            per = missions.setdefault(mission_id, {})
            per[op] = per.get(op, 0) + n
    out["kinds"] = kinds
    out["missions"] = missions
    return out


def error(detail: str) -> dict[str, Any]:
    """A refused client message; the connection stays open."""
    return {"op": "error", "detail": detail}


def pong(*, session_id: str, server_time_ns: int) -> dict[str, Any]:
    """The answer to a ping, with the server's ``session_id`` and wall clock (UNIX ns) as in :func:`server_info`."""
    return {"op": "pong", "session_id": session_id, "server_time_ns": server_time_ns}


def station_subscribed() -> dict[str, Any]:
    """Ack of ``subscribe_station``."""
    return {"op": "subscribed", "mission_id": None, "channels": ["station"]}


def station_event_frame(event: Mapping[str, Any]) -> dict[str, Any]:
    """One event of the station channel: a mission's lifecycle, or a UAV of no mission (``mission_id`` null)."""
    return {"op": "station_event", "mission_id": event.get("mission_id"), "event": event}
