"""The public API of the protocol package is pinned (a change here is a contract change)."""

from __future__ import annotations

import protocol


def test_public_api_is_pinned() -> None:
    assert set(protocol.__all__) == {
        "COMMAND_OPS", "DEFAULT_MAX_BYTES", "DEFAULT_PREFIX", "DEFAULT_ROUTER_ENDPOINT", "ENCODING", "ID_PATTERN",
        "ID_REGEX", "LOGGER_NAME", "LOOPBACK_PEER_LISTEN", "MAX_COMMAND_BYTES", "MESSAGE_TYPES", "UAV_MODES",
        "WIRE_VERSION", "Command", "CommandOp", "CommandReply", "DecodeError", "EncodeError", "GcsEvent", "Keys",
        "MalformedCounter", "Message", "Mode", "TargetState", "UavMode", "UavState", "add_zenoh_arguments",
        "build_config", "config_from_args", "decode", "encode", "free_loopback_port", "has_match", "kind_of",
        "mission_time_s", "now_ns", "open_router", "validate_endpoint", "validate_id", "validate_prefix",
    }  # fmt: skip
    for name in protocol.__all__:
        assert getattr(protocol, name) is not None
