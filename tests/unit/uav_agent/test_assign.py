"""The per-UAV assign (Command v2, docs/wire.md §5): what each UAV gets and what it refuses."""

from __future__ import annotations

import dataclasses
import json

import msgspec
import pytest

from protocol.codec import MAX_COMMAND_BYTES, DecodeError, decode, encode
from protocol.control import control_params
from protocol.messages import Command
from protocol.presets import load_preset
from skyring.offline import spec_loop_params
from uav_agent.swarm import plan_assignments
from uav_agent.vehicle import Vehicle

SPEC = load_preset("paper-4uav-ring")


def _cmds() -> dict[str, Command]:
    return dict(plan_assignments(SPEC, mission_id="m", t0_ns=0, time_scale=1.0, target_id="t"))


def test_each_uav_gets_its_slot_and_the_controller_the_offline_simulator_flies() -> None:
    cmds = _cmds()
    assert [cmds[u].slot for u in ("uav-1", "uav-3", "uav-2", "uav-4")] == [0, 1, 2, 3]
    for uid, cmd in cmds.items():
        back = decode(encode(cmd), Command, max_bytes=MAX_COMMAND_BYTES)
        assert back == cmd and back.v == 2
        v = Vehicle(uid, *SPEC.uavs[[u.id for u in SPEC.uavs].index(uid)].position_m, 0.0, parked=True)
        assert v.handle(back, 0, dt_s=0.05) == (True, "")
        assert v.mission is not None and v.mission.params == spec_loop_params(SPEC)  # same numbers as skyring sim
        assert (v.cruise_mps, v.turn_rate_max_radps, v.wind_mps) == (20.0, 0.3, (0.0, 0.0))


def test_the_assign_carries_no_other_uav_than_its_neighbours() -> None:
    obj = json.loads(encode(_cmds()["uav-1"]))
    assert "spec" not in obj and obj["neighbour_ids"] == ["uav-4", "uav-3"]
    others = {"uav-2"}  # not a neighbour of uav-1 in the CCW ring 1, 3, 2, 4
    assert not any(o in json.dumps(obj) for o in others)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"airspeed_min_mps": 16.0}, "airspeed_min_mps < nominal_airspeed_mps - airspeed_delta_max_mps"),
        ({"turn_rate_max_radps": 0.05}, "(nominal_airspeed_mps + airspeed_delta_max_mps)/standoff_radius_m"),
        ({"target_velocity_mps": [25.0, 0.0]}, "|T| < v"),
        ({"kappa": 1.0}, "Expected `float` < 1.0 - at `$.control.kappa`"),
        ({"n_uavs": 0}, "Expected `int` >= 1 - at `$.control.n_uavs`"),
        ({"architecture": "star"}, "Invalid enum value 'star' - at `$.control.architecture`"),
    ],
)
def test_an_assign_that_cannot_be_validated_is_refused_with_the_reason(change: dict[str, object], reason: str) -> None:
    obj = json.loads(encode(_cmds()["uav-1"]))
    obj["control"] |= change
    with pytest.raises(DecodeError) as info:
        decode(json.dumps(obj).encode(), Command, max_bytes=MAX_COMMAND_BYTES)
    assert info.value.reason.startswith("invalid command: ") and reason in info.value.reason


def test_the_vehicle_refuses_what_only_it_can_check() -> None:
    cmd = _cmds()["uav-1"]
    v = Vehicle("uav-1", 500.0, 500.0, 0.0, parked=True)
    own = msgspec.structs.replace(cmd, neighbour_ids=("uav-1", "uav-3"))
    assert v.handle(own, 0, dt_s=0.05) == (False, "a UAV cannot be its own neighbour")
    chain = msgspec.structs.replace(cmd, control=msgspec.structs.replace(cmd.control, architecture="chain"))
    assert v.handle(chain, 0, dt_s=0.05) == (False, "chain with 4 UAVs needs 0 or 1 neighbour ids, got 2")
    assert v.mission is None and v.mode == "idle"  # a refusal leaves the vehicle unchanged


def test_slot_beyond_the_formation_is_refused_on_decode() -> None:
    obj = json.loads(encode(_cmds()["uav-4"])) | {"slot": 4}
    with pytest.raises(DecodeError, match="slot 4 out of range for a formation of 4 UAVs"):
        decode(json.dumps(obj).encode(), Command, max_bytes=MAX_COMMAND_BYTES)


def test_control_params_mirror_the_loop_parameters() -> None:
    names = {f.name for f in dataclasses.fields(spec_loop_params(SPEC))}
    assert names - set(control_params(SPEC).__struct_fields__) == {"spacing_rad"}  # theta_d is in the command
