"""DESIGN §3: MissionSpec validation and slot ordering."""

import math

import pytest
from pydantic import ValidationError

from protocol.feasibility import InfeasibleMission
from protocol.mission import MissionSpec, slot_order
from protocol.presets import load_preset, preset_names


def _spec(**kw: object) -> dict[str, object]:
    base: dict[str, object] = {
        "uavs": [{"id": "uav-1", "position_m": [500, 500]}, {"id": "uav-2", "position_m": [-500, 0]}]
    }
    base.update(kw)
    return base


def test_presets_load_and_slot_orders() -> None:
    assert preset_names() == ["paper-2uav-moving", "paper-4uav-chain", "paper-4uav-ring", "single-uav-800"]
    ring = load_preset("paper-4uav-ring")
    assert [ring.uavs[i].id for i in slot_order(ring)] == ["uav-1", "uav-3", "uav-2", "uav-4"]
    chain = load_preset("paper-4uav-chain")
    assert [chain.uavs[i].id for i in slot_order(chain)] == ["uav-1", "uav-2", "uav-3", "uav-4"]
    assert chain.uavs[3].heading_rad == pytest.approx(-math.pi / 4)  # E35


def test_ccw_ties_keep_listing_order_and_bearings_wrap_to_0_2pi() -> None:
    spec = MissionSpec.model_validate(
        _spec(
            uavs=[
                {"id": "c", "position_m": [0, -400]},  # 270 deg (not -90)
                {"id": "a", "position_m": [400, 0]},  # 0 deg
                {"id": "b", "position_m": [800, 0]},  # 0 deg, tie -> after "a"
            ]
        )
    )
    assert [spec.uavs[i].id for i in slot_order(spec)] == ["a", "b", "c"]


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"standoff_radius_m": float("nan")}, "standoff_radius_m"),
        ({"wind_mps": [0, float("inf")]}, "wind_mps.1"),
        ({"bogus": 1}, "bogus"),
        ({"architecture": "star"}, "architecture"),
        ({"uavs": []}, "uavs"),
        ({"uavs": [{"id": "x", "position_m": [1, 1]}, {"id": "x", "position_m": [5, 5]}]}, "duplicate UAV id"),
        ({"uavs": [{"id": "x", "position_m": [0.5, 0.2]}]}, "within 1 m of the target"),
        ({"uavs": [{"id": "Bad_ID", "position_m": [500, 1]}]}, "uavs.0.id"),
    ],
)
def test_validation_names_the_field(patch: dict[str, object], needle: str) -> None:
    with pytest.raises(ValidationError) as ei:
        MissionSpec.model_validate(_spec(**patch))
    text = str(ei.value)
    assert needle in text


@pytest.mark.parametrize(
    ("patch", "condition"),
    [
        ({"airspeed_min_mps": 15.0}, "airspeed_min_mps < nominal_airspeed_mps - airspeed_delta_max_mps"),
        ({"airspeed_max_mps": 24.0}, "nominal_airspeed_mps + airspeed_delta_max_mps <= airspeed_max_mps"),
        ({"standoff_radius_m": 80.0}, "turn_rate_max_radps"),
    ],
)
def test_physics_rejections_name_the_condition(patch: dict[str, object], condition: str) -> None:
    with pytest.raises(ValidationError) as ei:
        MissionSpec.model_validate(_spec(**patch))
    assert condition in str(ei.value)
    # the same check raised directly is an InfeasibleMission (a ValueError)
    with pytest.raises(InfeasibleMission) as e2:
        MissionSpec.model_validate(_spec()).model_copy(update=patch).feasibility()
    assert condition in e2.value.condition
    assert isinstance(e2.value, ValueError)


def test_round_trip_json() -> None:
    spec = load_preset("paper-2uav-moving")
    again = MissionSpec.model_validate_json(spec.model_dump_json())
    assert again == spec
    assert spec.lumped_unknown_mps() == (5.0, -3.0)
    assert spec.mu_th_m2 == 300.0**2
