"""On board (issue 15): a host ignores an implausible neighbour state and counts it by kind in its stats."""

from __future__ import annotations

from typing import Any

from protocol import UavState, encode
from protocol.plausible import FLEET_LIMITS
from uav_agent.host import AgentHost
from uav_agent.vehicle import Sample, Vehicle, neighbour_limits

STAMP0 = 1_700_000_000_000_000_000


def _state(seq: int, x_m: float, t_s: float) -> bytes:
    st = UavState(
        uav_id="uav-2", seq=seq, t_s=t_s, stamp_ns=STAMP0 + round(t_s * 1e9), x_m=x_m, y_m=0.0, z_m=120.0,
        heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="idle",
    )  # fmt: skip
    return encode(st)


def test_an_implausible_neighbour_state_is_ignored_and_counted() -> None:
    reader = Vehicle("uav-1", 500.0, 0.0, 0.0)
    host: Any = AgentHost(None, [reader])  # type: ignore[arg-type]  # no I/O here: the intake only
    got = [host._decode("uav-2", _state(k, 300.0 + 2.0 * k, 0.1 * k), 0.1 * k, [reader]) for k in range(5)]
    assert all(isinstance(s, Sample) for s in got)
    spoof = host._decode("uav-2", _state(5, 5000.0, 0.5), 0.5, [reader])
    assert spoof is None
    after = host._decode("uav-2", _state(5, 310.0, 0.5), 0.5, [reader])
    assert isinstance(after, Sample) and after.x_m == 310.0
    assert host.snapshot()["implausible"] == {"speed": 1}


def test_neighbours_are_judged_with_the_readers_mission_limits_else_the_fleets() -> None:
    assert neighbour_limits([Vehicle("uav-1", 500.0, 0.0, 0.0)]) is FLEET_LIMITS
