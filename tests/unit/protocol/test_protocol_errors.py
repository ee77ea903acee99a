"""pydantic's validation errors as one line (protocol.errors): the one home of every caller's format."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, Field, ValidationError, field_validator

from protocol.errors import VALUE_ERROR_PREFIX, field_errors, one_line, path_or_root
from protocol.mission import MissionSpec
from protocol.presets import load_preset


class _Leg(BaseModel):
    speed_mps: float = Field(gt=0)


class _Plan(BaseModel):
    name: str
    legs: list[_Leg]

    @field_validator("name")
    @classmethod
    def _named(cls, v: str) -> str:
        if not v:
            raise ValueError("name must not be empty")
        return v


def _error(data: object) -> ValidationError:
    with pytest.raises(ValidationError) as e:
        _Plan.model_validate(data)
    return e.value


def test_field_errors_are_dotted_paths_without_the_value_error_prefix() -> None:
    err = _error({"name": "", "legs": [{"speed_mps": 1.0}, {"speed_mps": -2.0}]})
    assert field_errors(err) == [
        ("name", "name must not be empty"),
        ("legs.1.speed_mps", "Input should be greater than 0"),
    ]
    assert all(not m.startswith(VALUE_ERROR_PREFIX) for _, m in field_errors(err))
    assert str(err.errors()[0]["msg"]).startswith(VALUE_ERROR_PREFIX)  # what the prefix strip is for


def test_one_line_counts_the_others_or_lists_them() -> None:
    err = _error({"name": "", "legs": [{"speed_mps": 0.0}]})
    assert one_line(err) == "name: name must not be empty (+1 more)"
    assert one_line(err, every=True) == "name: name must not be empty; legs.0.speed_mps: Input should be greater than 0"
    assert one_line(_error({"name": "a", "legs": [{"speed_mps": "fast"}]})) == (
        "legs.0.speed_mps: Input should be a valid number, unable to parse string as a number"
    )  # one error: nothing counted


def test_root_errors_empty_lists_and_labels() -> None:
    root = _error([1, 2])
    assert field_errors(root) == [("", "Input should be a valid dictionary or instance of _Plan")]
    assert one_line(root) == "Input should be a valid dictionary or instance of _Plan"
    assert one_line(root, label=path_or_root) == "(root): Input should be a valid dictionary or instance of _Plan"
    assert one_line([], empty="invalid request") == "invalid request"
    assert one_line([]) == "invalid"
    fastapi_style = [{"loc": ("body", "uavs", 0, "id"), "msg": "String should match pattern", "type": "x"}]
    assert one_line(fastapi_style) == "body.uavs.0.id: String should match pattern"
    assert one_line(_error({"legs": []}), label=str.upper) == "NAME: Field required"


def test_a_mission_spec_error_names_its_field_path() -> None:
    data = load_preset("paper-4uav-ring").model_dump(mode="json")
    data["uavs"][2]["id"] = "Bad Id!"
    with pytest.raises(ValidationError) as e:
        MissionSpec.model_validate(data)
    line = one_line(e.value, label=path_or_root)
    assert line.startswith("uavs.2.id: String should match pattern"), line
