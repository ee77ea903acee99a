"""The host's state message of a vehicle (AgentHost.state_of, DESIGN §4): the per-vehicle template
(fields that change only with the mode or mission) gives the message built field by field."""

from __future__ import annotations

import math
from typing import Any

from protocol import UavState, decode, encode
from protocol.presets import load_preset
from tests.unit.uav_agent.test_vehicle_engine import CFG, _cmd, _run
from uav_agent.host import AgentHost, _ground_velocity
from uav_agent.swarm import plan_assignments
from uav_agent.vehicle import Vehicle


def field_by_field(v: Vehicle, seq: int, now_ns: int) -> UavState:
    vx, vy = _ground_velocity(v)
    tracking = v.mode == "tracking"
    return UavState(
        uav_id=v.uav_id, seq=seq, t_s=v.t_s, stamp_ns=now_ns, x_m=v.x_m, y_m=v.y_m, z_m=v.altitude_m,
        heading_rad=v.heading_rad, airspeed_mps=0.0 if v.parked else v.airspeed_mps,
        turn_rate_radps=0.0 if v.parked else v.turn_rate_radps, vx_mps=vx, vy_mps=vy, mode=v.mode,  # type: ignore[arg-type]
        mission_id=v.mission.mission_id if v.mission else None, slot=v.mission.slot if v.mission else None,
        degraded=v.degraded, estimate_x_mps=v.estimate_mps[0], estimate_y_mps=v.estimate_mps[1],
        range_m=v.range_m if tracking else None, bearing_rad=v.bearing_rad if tracking else None,
    )  # fmt: skip


def test_state_of_equals_the_message_built_field_by_field_through_every_mode_change() -> None:
    spec = load_preset("paper-4uav-ring")
    uid, assign = next(iter(plan_assignments(spec, mission_id="m-1", t0_ns=0, time_scale=1.0, target_id="t")))
    v = Vehicle(uid, 300.0, -200.0, 0.4, parked=True)
    v.t0_ns, v.time_scale = 0, 1.0
    host: Any = AgentHost(None, [v])  # type: ignore[arg-type]  # no I/O: the message only
    seen = []

    def check(now_ns: int) -> None:
        want = field_by_field(v, v.seq, now_ns)
        got = host.state_of(v, now_ns)
        assert got == want and encode(got) == encode(want)
        seen.append((got.mode, got.mission_id, got.slot, got.range_m is None))

    check(1)  # parked idle, no mission
    for op, cmd in (("assign", assign), ("start", _cmd("start", "s")), ("hold", _cmd("hold", "h")),
                    ("resume", _cmd("resume", "r")), ("release", _cmd("release", "x"))):  # fmt: skip
        assert v.handle(cmd, 0, dt_s=CFG.control_dt_s) == (True, ""), op
        _run([v], v.t_s + 0.5)
        check(2)
        check(3)  # the same template again
    assert [s[0] for s in seen] == ["idle", "assigned", "assigned", "tracking", "tracking", "hold", "hold",
                                    "tracking", "tracking", "released", "released"]  # fmt: skip
    assert {s[1] for s in seen} == {None, "m-1"} and any(not s[3] for s in seen)  # tracking carries range
    v.altitude_m = 150.0  # a new altitude is a new template too
    check(4)
    assert decode(encode(host.state_of(v, 5)), UavState).z_m == 150.0
    assert math.isfinite(host.state_of(v, 6).x_m)
