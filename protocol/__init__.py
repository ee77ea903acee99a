"""Skyring wire contract (DESIGN §4, docs/wire.md), shared by UAV agents and the ground station.

Modules: :mod:`protocol.mission` (the MissionSpec, DESIGN §3), :mod:`protocol.feasibility`
(CONTROL_SPEC §8 conditions), :mod:`protocol.control` (one UAV's controller parameters, the
payload of its assign), :mod:`protocol.presets` (shipped specs), :mod:`protocol.keys` (key
expressions and the id rule), :mod:`protocol.fields` and :mod:`protocol.messages` (typed
messages), :mod:`protocol.codec` (JSON encode/decode), :mod:`protocol.errors` (validation
errors as one line), :mod:`protocol.malformed` (counting and rate-limited logging of bad
payloads), :mod:`protocol.zenoh_config` (the one Zenoh config helper), :mod:`protocol.clock`
(mission time, the time-scale range). Imports zenoh, msgspec and pydantic, no project package
(DESIGN §2). The names below are the pinned public API; the mission, control and
feasibility contracts are imported from their modules.
"""

from protocol.clock import mission_time_s, now_ns
from protocol.codec import (
    DEFAULT_MAX_BYTES,
    ENCODING,
    MAX_COMMAND_BYTES,
    DecodeError,
    EncodeError,
    decode,
    encode,
)
from protocol.keys import DEFAULT_PREFIX, ID_PATTERN, ID_REGEX, Keys, validate_id, validate_prefix
from protocol.malformed import LOGGER_NAME, MalformedCounter
from protocol.messages import (
    COMMAND_OPS,
    MESSAGE_TYPES,
    UAV_MODES,
    WIRE_VERSION,
    Command,
    CommandOp,
    CommandReply,
    GcsEvent,
    Message,
    TargetState,
    UavMode,
    UavState,
    kind_of,
)
from protocol.zenoh_config import (
    DEFAULT_ROUTER_ENDPOINT,
    LOOPBACK_PEER_LISTEN,
    Mode,
    add_zenoh_arguments,
    build_config,
    config_from_args,
    free_loopback_port,
    has_match,
    open_router,
    validate_endpoint,
)

__all__ = [
    "COMMAND_OPS",
    "DEFAULT_MAX_BYTES",
    "DEFAULT_PREFIX",
    "DEFAULT_ROUTER_ENDPOINT",
    "ENCODING",
    "ID_PATTERN",
    "ID_REGEX",
    "LOGGER_NAME",
    "LOOPBACK_PEER_LISTEN",
    "MAX_COMMAND_BYTES",
    "MESSAGE_TYPES",
    "UAV_MODES",
    "WIRE_VERSION",
    "Command",
    "CommandOp",
    "CommandReply",
    "DecodeError",
    "EncodeError",
    "GcsEvent",
    "Keys",
    "MalformedCounter",
    "Message",
    "Mode",
    "TargetState",
    "UavMode",
    "UavState",
    "add_zenoh_arguments",
    "build_config",
    "config_from_args",
    "decode",
    "encode",
    "free_loopback_port",
    "has_match",
    "kind_of",
    "mission_time_s",
    "now_ns",
    "open_router",
    "validate_endpoint",
    "validate_id",
    "validate_prefix",
]
