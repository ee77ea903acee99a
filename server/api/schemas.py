"""Request and response models of the REST API (DESIGN §5), apart from the store's rows.

The event models (:class:`EventOut`, :class:`~server.services.events.EmittedEventOut`) live with
the events (:mod:`server.services.events`), shared with the WebSocket feed; ``EventOut`` is
re-exported here.

Requests forbid unknown fields and non-finite numbers; responses document every field with
its unit. The MissionSpec itself (:class:`protocol.mission.MissionSpec`) is the body of
``POST /missions`` and ``POST /feasibility`` (DESIGN §3, contract).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat

from server.services.events import EmittedEventOut, EventOut

__all__ = [
    "CommandBody",
    "CommandResultOut",
    "EventOut",
    "EventsOut",
    "FeasibilityOut",
    "GraphOut",
    "HealthOut",
    "JoinBody",
    "MissionList",
    "MissionMetricsOut",
    "MissionOut",
    "MissionUavOut",
    "OperationOut",
    "ReadyOut",
    "StartBody",
    "TelemetryOut",
    "UavList",
    "UavOut",
]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class StartBody(_Body):
    """Optional body of ``POST /missions/{id}/start``: the mission clock (DESIGN §7)."""

    time_scale: StrictFloat = Field(1.0, gt=0, le=1000, description="mission seconds per wall second (1 = real time)")
    lead_s: StrictFloat = Field(1.0, ge=0, le=60, description="wall seconds from now to the mission epoch t0")

    model_config = ConfigDict(json_schema_extra={"examples": [{"time_scale": 20.0, "lead_s": 1.0}]})


class JoinBody(_Body):
    """Body of ``POST /missions/{id}/uavs``: a UAV to add, placed by its current bearing."""

    uav_id: str = Field(min_length=1, max_length=63)

    model_config = ConfigDict(json_schema_extra={"examples": [{"uav_id": "uav-5"}]})


class CommandBody(_Body):
    """Body of ``POST /uavs/{id}/commands``."""

    op: Literal["hold", "resume", "return", "release"] = Field(
        description="hold: loiter in place of the slot; resume: back to tracking; return: fly home and leave the "
        "formation; release: leave the mission (the formation is re-planned without it)"
    )

    model_config = ConfigDict(json_schema_extra={"examples": [{"op": "hold"}]})


class CommandResultOut(BaseModel):
    """How one UAV answered one command (after retries)."""

    uav_id: str
    op: str
    outcome: Literal["ok", "refused", "no_reply"]
    reason: str = Field(description="empty for ok; the agent's refusal or why no reply came")
    command_id: str
    attempts: int
    mode: str | None = Field(description="the UAV's mode from its reply")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "uav_id": "uav-2",
                    "op": "hold",
                    "outcome": "ok",
                    "reason": "",
                    "command_id": "api.hold.3f2a9c1b7d4e5f60",
                    "attempts": 1,
                    "mode": "hold",
                }
            ]
        }
    )


class MissionUavOut(BaseModel):
    """One UAV's place in the formation flown now."""

    uav_id: str
    slot: int = Field(description="0-based position in the formation")
    neighbour_ids: list[str] = Field(description="UAVs it listens to (a_ij = 1): chain [ahead], ring [prev, next]")
    spacing_rad: float = Field(description="theta_d, desired spacing (rad)")
    spacing_deg: float
    gap_prev_rad: float | None = None
    gap_next_rad: float | None = None
    active: bool = Field(description="acked start and not lost or removed since")
    link: str | None = Field(None, description="active | stale | lost, as the fleet registry sees it now")


class MissionOut(BaseModel):
    """A mission: its spec, lifecycle state, clock and formation."""

    id: str
    name: str
    state: Literal["draft", "assigned", "running", "completed", "aborted"]
    architecture: str
    ordering: str
    target_id: str
    t0_ns: int | None = Field(description="mission epoch, UNIX ns (None before start)")
    time_scale: float
    created_at: datetime
    updated_at: datetime
    version: int = Field(description="store version, bumped by every change")
    spec: dict[str, Any] = Field(description="the MissionSpec flown now (after a re-plan: its remaining UAVs)")
    uavs: list[MissionUavOut] = Field(description="the formation in slot order (empty before start)")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "m-3f2a9c1b7d4e",
                    "name": "paper-4uav-ring",
                    "state": "running",
                    "architecture": "ring",
                    "ordering": "as_listed",
                    "target_id": "target-1",
                    "t0_ns": 1765640000000000000,
                    "time_scale": 1.0,
                    "created_at": "2026-12-13T17:00:00Z",
                    "updated_at": "2026-12-13T17:00:01Z",
                    "version": 3,
                    "spec": {"name": "paper-4uav-ring", "architecture": "ring", "standoff_radius_m": 300.0},
                    "uavs": [
                        {
                            "uav_id": "uav-1",
                            "slot": 0,
                            "neighbour_ids": ["uav-4", "uav-3"],
                            "spacing_rad": 1.5708,
                            "spacing_deg": 90.0,
                            "gap_prev_rad": None,
                            "gap_next_rad": None,
                            "active": True,
                            "link": "active",
                        }
                    ],
                }
            ]
        }
    )


class MissionList(BaseModel):
    missions: list[MissionOut]
    count: int


class OperationOut(BaseModel):
    """The result of an operation on a mission: the mission after it, a result per UAV commanded, the events."""

    mission: MissionOut
    results: dict[str, CommandResultOut]
    events: list[EmittedEventOut]


class GraphOut(BaseModel):
    """The information architecture as a graph (CONTROL_SPEC §9.4)."""

    mission_id: str
    architecture: str
    ordering: str
    slot_ids: list[str]
    kind: str
    ids: list[str]
    adjacency: list[list[int]] = Field(description="a_ij = 1 when UAV i listens to UAV j (slot order)")
    in_degree: list[int]
    laplacian: list[list[float]] = Field(description="L = D - A; every row sums to 0")
    eigenvalues: list[list[float]] = Field(description="eigenvalues of L as [real, imag]")
    has_spanning_tree: bool
    edges: list[list[str]] = Field(description="[listener, source] pairs")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "mission_id": "m-1",
                    "architecture": "chain",
                    "ordering": "as_listed",
                    "slot_ids": ["uav-1", "uav-2"],
                    "kind": "chain",
                    "ids": ["uav-1", "uav-2"],
                    "adjacency": [[0, 1], [0, 0]],
                    "in_degree": [1, 0],
                    "laplacian": [[1.0, -1.0], [0.0, 0.0]],
                    "eigenvalues": [[1.0, 0.0], [0.0, 0.0]],
                    "has_spanning_tree": True,
                    "edges": [["uav-1", "uav-2"]],
                }
            ]
        }
    )


class TelemetryOut(BaseModel):
    """Stored samples of a mission (decimated per UAV to at most ``max_points``)."""

    mission_id: str
    count: int
    max_points: int | None
    samples: list[dict[str, Any]] = Field(description="ordered by UAV then mission time; fields as in docs/wire.md")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "mission_id": "m-1",
                    "count": 1,
                    "max_points": 2000,
                    "samples": [
                        {
                            "mission_id": "m-1",
                            "uav_id": "uav-1",
                            "seq": 812,
                            "t_s": 81.2,
                            "stamp_ns": 1765640081200000000,
                            "received_ns": 1765640081201000000,
                            "x_m": 212.1,
                            "y_m": 212.2,
                            "z_m": 120.0,
                            "heading_rad": 2.36,
                            "airspeed_mps": 20.4,
                            "turn_rate_radps": 0.067,
                            "vx_mps": -14.4,
                            "vy_mps": 14.4,
                            "mode": "tracking",
                            "slot": 0,
                            "degraded": False,
                            "estimate_x_mps": 0.0,
                            "estimate_y_mps": 0.0,
                            "range_m": 300.0,
                            "bearing_rad": 0.785,
                        }
                    ],
                }
            ]
        }
    )


class EventsOut(BaseModel):
    mission_id: str
    events: list[EventOut]
    count: int

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "mission_id": "m-1",
                    "count": 1,
                    "events": [
                        {
                            "id": 7,
                            "mission_id": "m-1",
                            "type": "mission.converged",
                            "detail": {
                                "t_s": 257.8,
                                "radius_error_max_m": 0.02,
                                "spacing_error_max_deg": 0.9,
                                "n_uavs": 4,
                                "slot_ids": ["uav-1", "uav-3", "uav-2", "uav-4"],
                            },
                            "actor": "ground-station",
                            "result": None,
                            "t_s": 267.8,
                            "stamp_ns": 1765640267800000000,
                            "created_at": "2026-12-13T17:04:27+00:00",
                        }
                    ],
                }
            ]
        }
    )


class UavOut(BaseModel):
    """A UAV as the ground station knows it: link state (active / stale / lost), last seen, mission."""

    uav_id: str
    link: Literal["active", "stale", "lost"] | None = Field(description="None: heard in the past, not since start")
    reason: str
    first_seen_ns: int
    last_seen_ns: int
    token: bool | None = Field(description="liveliness token: present, deleted, never seen")
    samples: int
    mode: str | None
    mission_id: str | None = Field(description="the mission its last state names")
    slot: int | None
    degraded: bool | None
    missions: list[str] = Field(description="running missions whose formation holds it")
    last_state: dict[str, Any] | None

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "uav_id": "uav-1",
                    "link": "active",
                    "reason": "",
                    "first_seen_ns": 1765640000000000000,
                    "last_seen_ns": 1765640081200000000,
                    "token": True,
                    "samples": 812,
                    "mode": "tracking",
                    "mission_id": "m-1",
                    "slot": 0,
                    "degraded": False,
                    "missions": ["m-1"],
                    "last_state": None,
                }
            ]
        }
    )


class UavList(BaseModel):
    uavs: list[UavOut]
    count: int


class FeasibilityOut(BaseModel):
    """``POST /feasibility``: whether a MissionSpec would be accepted, and why not."""

    feasible: bool
    errors: list[dict[str, Any]] = Field(description="violated conditions: {loc, msg}")
    warnings: list[str] = Field(description="conservative sufficient conditions that fail (not errors)")
    figures: dict[str, float] = Field(default_factory=dict, description="the numbers the conditions compare")
    slot_order: list[str] = Field(default_factory=list)
    spacing_deg: float | None = None
    predicted_convergence: dict[str, Any] | None = Field(
        None, description="docs/control_laws.md §Predicted convergence"
    )

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "feasible": False,
                    "errors": [{"loc": "", "msg": "infeasible: nominal + delta <= airspeed_max: 34.0 > 30.0 m/s"}],
                    "warnings": [],
                    "figures": {},
                    "slot_order": [],
                    "spacing_deg": None,
                }
            ]
        }
    )


class MissionMetricsOut(BaseModel):
    """``GET /missions/{id}/metrics``: stored sample counts and, while running, the live metrics."""

    mission_id: str
    state: str
    live: bool = Field(description="live metrics present (the mission is running)")
    stored_samples: dict[str, int] = Field(description="stored telemetry rows per UAV")
    stored_samples_total: int
    n_uavs: int = Field(description="active UAVs of the formation")
    spacing_deg: float | None = Field(description="theta_d of the formation (deg)")
    t_s: float | None = None
    n_present: int | None = None
    radius_error_m: dict[str, float | None] | None = Field(None, description="r_i - r_d per UAV (m)")
    spacing_error_deg: dict[str, float | None] | None = Field(None, description="per UAV (deg); chain leader: null")
    radius_error_max_m: float | None = None
    spacing_error_max_deg: float | None = None
    airspeed_mps: dict[str, float | None] | None = None
    link: dict[str, str | None] | None = Field(None, description="per UAV: active, stale, lost (null: unknown)")
    min_separation_m: float | None = None
    converged: bool | None = None
    converged_at_s: float | None = None
    alerts: list[dict[str, Any]] | None = None
    version: int | None = None

    model_config = ConfigDict(
        extra="allow",
        json_schema_extra={
            "examples": [
                {
                    "mission_id": "m-1",
                    "state": "running",
                    "live": True,
                    "stored_samples": {"uav-1": 812},
                    "stored_samples_total": 812,
                    "n_uavs": 1,
                    "spacing_deg": 360.0,
                    "t_s": 81.2,
                    "n_present": 1,
                    "radius_error_m": {"uav-1": 0.01},
                    "spacing_error_deg": {"uav-1": None},
                    "radius_error_max_m": 0.01,
                    "spacing_error_max_deg": None,
                    "airspeed_mps": {"uav-1": 20.0},
                    "link": {"uav-1": "active"},
                    "min_separation_m": None,
                    "converged": True,
                    "converged_at_s": 60.3,
                    "alerts": [],
                    "version": 1,
                }
            ]
        },
    )


class HealthOut(BaseModel):
    status: Literal["ok"]
    version: str

    model_config = ConfigDict(json_schema_extra={"examples": [{"status": "ok", "version": "0.1.0"}]})


class ReadyOut(BaseModel):
    ready: bool
    checks: dict[str, str] = Field(description="store, zenoh, writer, manager, recovery: 'ok' or why not")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "ready": True,
                    "checks": {"store": "ok", "zenoh": "ok", "writer": "ok", "manager": "ok", "recovery": "ok"},
                }
            ]
        }
    )
