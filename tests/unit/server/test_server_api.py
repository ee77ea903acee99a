"""The ground station's public names, pinned (cf. httpx tests/test_exported_members.py)."""

from __future__ import annotations

import ast
import importlib
import pathlib

import pytest

PUBLIC = {
    "server.api.auth": [
        "ANONYMOUS_ADMIN",
        "BOOTSTRAP_ADMIN_NAME",
        "ENV_ADMIN_NAME",
        "Admin",
        "Authenticator",
        "Operator",
        "Principal",
        "Viewer",
        "authorize",
        "bearer_token",
        "require",
        "role_allows",
        "route_refusal",
        "token_from",
    ],
    "server.bus.base": [
        "Bus",
        "BusError",
        "CallbackList",
        "LivelinessCallback",
        "Registration",
        "StateCallback",
        "StateCallbacks",
        "StateSource",
        "StatesCallback",
        "TargetStateCallback",
    ],
    "server.clock": ["Clock", "ManualClock", "SystemClock"],
    "server.live.targets": ["TargetTracks"],
    "server.fleet.commands": ["CommandPolicy", "CommandSender", "Outcome", "SUPERSEDED", "UavResult"],
    "server.fleet.registry": ["LINK_STATES", "FleetRegistry", "LinkState", "LinkTransition", "UavRecord"],
    "server.formation.manager": ["FormationManager", "JoinError", "OperationResult"],
    "server.hub.fanout": [
        "CLOSE_GOING_AWAY",
        "CLOSE_INTERNAL_ERROR",
        "CLOSE_POLICY_VIOLATION",
        "CLOSE_TOO_BIG",
        "Hub",
        "WebSocketLike",
    ],
    "server.hub.batch": ["batch_round", "state_ids"],
    "server.hub.buffers": [
        "CATCH_UP_PERIODS",
        "CONTROL_LANE_SIZE",
        "EXPECT_WINDOW_S",
        "FLUSH_SLACK_S",
        "HOLD_PERIODS",
        "MAX_AGE_PERIODS",
        "PACE_ROUNDS",
        "OutQueue",
        "RoundOffer",
        "Subscription",
        "round_key",
    ],
    "server.hub.frame_text": ["FrameText"],
    "server.fleet.inbox": ["BusInbox", "DrainStats"],
    "server.bus.memory_bus": ["ACK_MODE", "Ack", "InMemoryBus", "LostReply", "Refuse", "SentCommand", "Silent", "Step"],
    "server.formation.mission": [
        "MISSION_STATES",
        "Mission",
        "MissionNotFound",
        "MissionState",
        "MissionStateError",
        "plan_detail",
    ],
    "server.formation.regap": ["GapRefreshWatch", "PendingRefresh"],
    "server.formation.outcomes": [
        "JoinError",
        "OperationResult",
        "Refusal",
        "plain",
        "reason_of",
        "results_detail",
        "why",
    ],
    "server.formation.replan": [
        "Replanner",
        "current_bearing_rad",
        "current_bearings",
        "differs",
        "fresh_gaps",
        "NewFormation",
        "new_formation",
        "replan_detail",
        "spec_for",
    ],
    "server.api.routes.tokens": ["TokenCreate", "TokenCreated", "TokenPublic", "router"],
    "server.api.routes.ws": [
        "BEARER_PREFIX",
        "CLOSE_UNAUTHORIZED",
        "SUBPROTOCOL",
        "Authenticator",
        "Principal",
        "Station",
        "bearer_token",
        "offered_subprotocols",
        "router",
    ],
    "server.api.routes.session": ["WhoamiOut", "WsTicketOut", "router"],
    "server.api.routes.presets": ["PresetOut", "PresetsOut", "router"],
    "server.logredact": ["REDACTED", "RedactSecrets", "install", "redact"],
    "server.services.tickets": ["MAX_TICKETS", "TICKET_PREFIX", "TICKET_TTL_S", "IssuedTicket", "TicketBook"],
    "server.services.presets": ["PresetInfo", "preset", "presets"],
    "server.formation.supervisor": ["FleetSupervisor", "StepReport"],
    "server.hub.messages": [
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
    ],
    "server.bus.zenoh_bus": ["ZenohBus", "ZenohStates", "decode_state_sample"],
    "server.ingest.source": [
        "IngestHealth",
        "IngestSource",
        "LocalIngest",
        "RelayedIngest",
        "open_ingest",
        "spawn_ingest",
    ],
    "server.ingest.gate_link": [
        "MAX_NOTES",
        "WorkerGate",
        "limits_line",
        "merge_notes",
        "parse_limits_line",
        "parse_notes",
    ],
    "server.ingest.states": [
        "Followed",
        "Gate",
        "GatedStates",
        "LiveBuffer",
        "SeqCounter",
        "StateGate",
        "followed_limits",
        "ingest_report",
        "mission_limits",
        "state_sample",
        "store",
        "stored_seqs",
    ],
    "server.services": ["Services", "build_services"],
    "server.services.errors": [
        "CommandNoReply",
        "CommandRefused",
        "InvalidParameter",
        "InvalidState",
        "InvalidValue",
        "JoinFailed",
        "JoinRefused",
        "LastAdminToken",
        "MissionNotFound",
        "PresetNotFound",
        "ServiceError",
        "StartFailed",
        "TokenNotFound",
        "UavNotFound",
        "Unavailable",
        "translated",
    ],
    "server.services.events": [
        "ACTOR",
        "EmittedEventOut",
        "EventFilter",
        "EventLog",
        "EventOut",
        "MAX_PENDING_EVENTS",
        "Publish",
        "PublishStation",
        "STATION_TYPES",
        "for_station",
    ],
    "server.services.fleet": ["LEAVES_FORMATION", "FleetService", "checked_uav_id"],
    "server.services.jobs": ["ManagerJobs", "Submit"],
    "server.services.live": ["LiveMetrics"],
    "server.services.mission_data": ["CSV_CHUNK_ROWS", "MAX_FRAME_CELLS", "MissionData", "MissionGraph", "csv_text"],
    "server.formation.preview": ["RemovalPreview", "preview_removal"],
    "server.services.release_preview": ["preview_detail", "release_preview"],
    "server.services.missions": ["MissionService", "MissionView", "Operation", "checked_mission_id", "mission_exists"],
    "server.services.tokens": ["Revoker", "TokenService"],
}


@pytest.mark.parametrize("module", sorted(PUBLIC))
def test_public_names(module: str) -> None:
    mod = importlib.import_module(module)
    assert sorted(mod.__all__) == sorted(PUBLIC[module])
    for name in mod.__all__:
        assert hasattr(mod, name), f"{module}.{name}"


def test_routes_call_services_only() -> None:
    """Issue 12: the routes reach no part of the station (manager, engine, persister): they call services."""
    root = pathlib.Path(importlib.import_module("server.api.routes").__file__ or "").parent
    for path in sorted(root.glob("*.py")):
        if path.name == "health.py":  # the probes report on the parts themselves
            continue
        text = path.read_text()
        for part in ("station.manager", "station.engine", "station.persister", "server.station"):
            assert part not in text, f"{path.name}: {part}"


def test_server_never_imports_the_agents() -> None:
    """DESIGN §2: uav_agent and server never import each other."""
    root = pathlib.Path(importlib.import_module("server").__file__ or "").parent
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            assert not any(n == "uav_agent" or n.startswith("uav_agent.") for n in names), f"{path}: {names}"
