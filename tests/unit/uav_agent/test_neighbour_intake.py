"""On board (issue 15): a host ignores an implausible neighbour state and counts it by kind in its stats."""

from __future__ import annotations

from typing import Any

from protocol import UavState, encode
from protocol.plausible import FLEET_LIMITS, fix_of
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


def test_a_remote_claim_on_a_local_vehicles_key_is_judged_against_its_own_states() -> None:
    reader = Vehicle("uav-1", 500.0, 0.0, 0.0)
    host: Any = AgentHost(None, [reader])  # type: ignore[arg-type]
    for k in range(3):  # uav-2's own states, handed over in the host (never decoded)
        st = UavState(
            uav_id="uav-2", seq=k, t_s=0.1 * k, stamp_ns=STAMP0 + round(0.1 * k * 1e9), x_m=300.0 + 2.0 * k,
            y_m=0.0, z_m=120.0, heading_rad=0.0, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0,
            mode="idle",
        )  # fmt: skip
        host.plausible.accept("uav-2", fix_of(st, 0.1 * k))
    # the first remote state on uav-2's key is a lie: judged against the host's own, not taken as a baseline
    assert host._decode("uav-2", _state(3, 5000.0, 0.3), 0.3, [reader]) is None
    assert host.snapshot()["implausible"] == {"speed": 1}
