"""The mission specification (DESIGN §3, contract) and slot ordering.

One pydantic v2 model, :class:`MissionSpec`, is the body of ``POST /api/v1/missions`` and the
file given to ``skyring sim``; an agent's assignment carries what its controller needs of it
(:mod:`protocol.control`). SI units, local ENU metres, radians, counter-clockwise circulation.
Unknown fields are rejected so a typo never silently falls back to a default. Cross-field
physics (CONTROL_SPEC §8) lives in :mod:`protocol.feasibility`; this module checks shapes,
finiteness, ranges and identity (ids follow :data:`protocol.keys.ID_REGEX`).

The numerics (``sim_core``) never see a spec: they take plain numbers. The conversions live
here, on the side that owns the spec: :func:`slot_order`, :func:`initial_bearings`,
:func:`layout` (architecture, slot ids and bearings for ``sim_core.formation.plan_formation``),
:func:`initial_states` (slot order) and :func:`listed_states` (listing order), and
:func:`protocol.control.control_params` (the controller's parameters).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, NamedTuple

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StringConstraints,
    field_validator,
    model_validator,
)

from protocol.feasibility import FeasibilityReport, Limits, assess
from protocol.keys import ID_REGEX

__all__ = [
    "AdaptiveSpec",
    "FormationLayout",
    "GeoOrigin",
    "MissionSpec",
    "TargetSpec",
    "UavSpec",
    "Vec2",
    "initial_bearings",
    "initial_states",
    "layout",
    "listed_states",
    "slot_ids",
    "slot_order",
]

TWO_PI = 2.0 * math.pi

FiniteFloat = Annotated[float, Field(allow_inf_nan=False, strict=True)]
"""A finite number; strict: a JSON boolean or string is refused, an integer is taken as a float."""
Vec2 = Annotated[tuple[FiniteFloat, FiniteFloat], Field(description="ENU (x east, y north)")]
UavId = Annotated[
    str,
    StringConstraints(pattern=ID_REGEX),
    Field(description="lowercase letters, digits and '-', as in Zenoh keys (STYLE)"),
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class TargetSpec(_Strict):
    """Target track at mission time 0: position (m, ENU) and constant velocity (m/s)."""

    position_m: Vec2 = (0.0, 0.0)
    velocity_mps: Vec2 = (0.0, 0.0)


class AdaptiveSpec(_Strict):
    """Adaptive wind/target estimator parameters (CONTROL_SPEC §7, §11.3–11.5)."""

    enabled: StrictBool = False
    bound_mps: StrictFloat = Field(6.0, gt=0, le=100, description="T*, box bound on each component of T")
    gamma: StrictFloat = Field(0.01, gt=0, le=100, description="adaptation gain, 1/(m s)")
    kappa: StrictFloat = Field(0.1, gt=0, lt=1, description="k_theta/gamma: fraction of v for phase correction")
    mu_th_m2: StrictFloat | None = Field(None, gt=0, description="phase-error weight mu_th (m^2); default rd^2 (§11.3)")
    capture_tolerance_rad: StrictFloat = Field(
        math.radians(1.0), gt=0, lt=math.pi, description="heading capture gate (§7 step 1)"
    )


class UavSpec(_Strict):
    """One UAV's identity and initial state (inertial ENU position m, heading rad from +x CCW)."""

    id: UavId
    position_m: Vec2
    heading_rad: StrictFloat = 0.0
    altitude_m: StrictFloat = Field(120.0, ge=0, le=10000)


class GeoOrigin(_Strict):
    """WGS84 anchor of the local ENU frame."""

    lat_deg: StrictFloat = Field(47.397, ge=-90, le=90)
    lon_deg: StrictFloat = Field(8.546, ge=-180, le=180)
    alt_m: StrictFloat = Field(488.0, ge=-500, le=10000)


class MissionSpec(_Strict):
    """Cooperative standoff-tracking mission (DESIGN §3)."""

    name: Annotated[str, StringConstraints(min_length=1, max_length=200)] = "mission"
    architecture: Literal["chain", "ring"] = "chain"
    standoff_radius_m: StrictFloat = Field(300.0, gt=0, le=1e5)
    nominal_airspeed_mps: StrictFloat = Field(20.0, gt=0, le=500)
    airspeed_delta_max_mps: StrictFloat = Field(5.0, ge=0, le=500)
    airspeed_min_mps: StrictFloat = Field(10.0, gt=0, le=500)
    airspeed_max_mps: StrictFloat = Field(30.0, gt=0, le=500)
    turn_rate_max_radps: StrictFloat = Field(0.3, gt=0, le=10)
    heading_gain_per_s: StrictFloat = Field(0.5, gt=0, le=100)
    heading_capture: Literal["saturated", "loiter"] = Field(
        "saturated",
        description="saturated feedback, or Summers' explicit loiter-circle capture (CONTROL_SPEC §6)",
    )
    target: TargetSpec = TargetSpec()
    wind_mps: Vec2 = (0.0, 0.0)
    adaptive: AdaptiveSpec = AdaptiveSpec()
    uavs: list[UavSpec] = Field(min_length=1, max_length=100_000)
    ordering: Literal["ccw", "as_listed"] = "ccw"
    origin: GeoOrigin = GeoOrigin()

    @field_validator("uavs")
    @classmethod
    def _unique_ids(cls, uavs: list[UavSpec]) -> list[UavSpec]:
        seen: set[str] = set()
        for u in uavs:
            if u.id in seen:
                raise ValueError(f"duplicate UAV id {u.id!r}")
            seen.add(u.id)
        return uavs

    @model_validator(mode="after")
    def _not_on_target(self) -> MissionSpec:
        tx, ty = self.target.position_m
        for i, u in enumerate(self.uavs):
            if math.hypot(u.position_m[0] - tx, u.position_m[1] - ty) < 1.0:
                raise ValueError(
                    f"uavs[{i}] ({u.id}) starts within 1 m of the target: the guidance field is "
                    "undefined at r = 0 (CONTROL_SPEC §3)"
                )
        return self

    @model_validator(mode="after")
    def _feasible(self) -> MissionSpec:
        self.feasibility()  # raises InfeasibleMission (a ValueError) naming the condition
        return self

    def limits(self) -> Limits:
        """The vehicle limits as used by :mod:`protocol.feasibility`."""
        return Limits(
            radius_m=self.standoff_radius_m,
            nominal_airspeed_mps=self.nominal_airspeed_mps,
            airspeed_delta_max_mps=self.airspeed_delta_max_mps,
            airspeed_min_mps=self.airspeed_min_mps,
            airspeed_max_mps=self.airspeed_max_mps,
            turn_rate_max_radps=self.turn_rate_max_radps,
        )

    def feasibility(self) -> FeasibilityReport:
        """CONTROL_SPEC §8 checks: raises on a hard violation, returns the warnings otherwise."""
        tx, ty = self.target.position_m
        ranges = tuple(math.hypot(u.position_m[0] - tx, u.position_m[1] - ty) for u in self.uavs)
        return assess(
            self.limits(),
            n_uavs=self.n_uavs,
            lumped_unknown_mps=self.lumped_unknown_mps(),
            initial_ranges_m=ranges,
            adaptive=self.adaptive.enabled,
            bound_mps=self.adaptive.bound_mps,
            gamma=self.adaptive.gamma,
            kappa=self.adaptive.kappa,
            loiter_capture=self.heading_capture == "loiter",
        )

    @property
    def n_uavs(self) -> int:
        return len(self.uavs)

    @property
    def spacing_rad(self) -> float:
        """Desired angular spacing theta_d = 2 pi / n (CONTROL_SPEC §9)."""
        return TWO_PI / len(self.uavs)

    @property
    def mu_th_m2(self) -> float:
        """Phase-error weight used by the estimator (default rd^2, §11.3)."""
        m = self.adaptive.mu_th_m2
        return self.standoff_radius_m**2 if m is None else m

    def lumped_unknown_mps(self) -> tuple[float, float]:
        """T = V_T - W from the spec's truth values (CONTROL_SPEC §2, S-21)."""
        vt, w = self.target.velocity_mps, self.wind_mps
        return (vt[0] - w[0], vt[1] - w[1])


def initial_bearings(spec: MissionSpec) -> list[float]:
    """Bearing of each listed UAV seen from the target, wrapped to [0, 2 pi)."""
    tx, ty = spec.target.position_m
    out = []
    for u in spec.uavs:
        b = math.atan2(u.position_m[1] - ty, u.position_m[0] - tx)
        out.append(b + TWO_PI if b < 0 else b)
    return out


def slot_order(spec: MissionSpec) -> list[int]:
    """Indices into ``spec.uavs`` in slot order (DESIGN §3 ``ordering``).

    ``ccw``: ascending initial bearing in [0, 2 pi), ties by listing order (stable sort);
    ``as_listed``: the list order. Chain: the last slot leads; ring: neighbours are adjacent slots.
    """
    if spec.ordering == "as_listed":
        return list(range(spec.n_uavs))
    bearings = initial_bearings(spec)
    return sorted(range(spec.n_uavs), key=lambda i: bearings[i])


def slot_ids(spec: MissionSpec) -> list[str]:
    """UAV ids in slot order."""
    return [spec.uavs[i].id for i in slot_order(spec)]


class FormationLayout(NamedTuple):
    """What ``sim_core.formation.plan_formation`` takes: ``plan_formation(*layout(spec))``."""

    architecture: Literal["chain", "ring"]
    slot_ids: list[str]
    bearings_rad: list[float]
    """Initial bearing of each UAV seen from the target, slot order, each in [0, 2 pi)."""


def layout(spec: MissionSpec) -> FormationLayout:
    """Architecture, slot ids and initial bearings (slot order) of a spec."""
    order = slot_order(spec)
    bearings = initial_bearings(spec)
    return FormationLayout(spec.architecture, [spec.uavs[i].id for i in order], [bearings[i] for i in order])


def listed_states(spec: MissionSpec) -> list[tuple[float, float, float]]:
    """(x m, y m, heading rad) of each UAV in listing order (inertial ENU)."""
    return [(u.position_m[0], u.position_m[1], u.heading_rad) for u in spec.uavs]


def initial_states(spec: MissionSpec) -> list[tuple[float, float, float]]:
    """(x m, y m, heading rad) of each UAV in slot order: the simulator's initial state."""
    listed = listed_states(spec)
    return [listed[i] for i in slot_order(spec)]
