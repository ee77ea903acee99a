"""What one UAV's controller needs of a mission: the payload of its ``assign`` (docs/wire.md §3).

An ``assign`` (:class:`protocol.messages.Command`, ``"v": 2``) no longer carries the whole
N-UAV :class:`~protocol.mission.MissionSpec`: each UAV gets its slot, neighbours and theta_d
in the command and, in ``control``, a :class:`ControlParams`: architecture and fleet size,
the gains and vehicle limits (CONTROL_SPEC §12), the declared target track at mission time 0,
the adaptive estimator's parameters (§7) and the wind that its simulated plant flies in
(truth for the plant only, never read by the controller). Its size does not grow with N.

Field names are those of ``sim_core.closed_loop.LoopParams`` so the agent builds its loop
parameters with ``sim_core.closed_loop.loop_params(control, spacing_rad=...)``. Decoding
checks every range and then the hard CONTROL_SPEC §8 conditions with the same maths as the
spec (:func:`protocol.feasibility.assess`): an assignment no spec could have produced is
refused with the violated condition named. Units: SI, ENU metres, radians, m/s.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Annotated, Literal

from msgspec import Meta, Struct

from protocol.feasibility import Limits, assess
from protocol.fields import PositionM, VelocityMps

if TYPE_CHECKING:
    from protocol.mission import MissionSpec

__all__ = ["ControlParams", "control_params"]

_Airspeed = Annotated[float, Meta(gt=0.0, le=500.0)]


class ControlParams(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One UAV's controller parameters (ranges as in :class:`~protocol.mission.MissionSpec`)."""

    architecture: Literal["chain", "ring"]
    n_uavs: Annotated[int, Meta(ge=1, le=100_000)]
    """UAVs in the formation (theta_d = 2 pi / n_uavs; the agent checks its neighbour count)."""
    radius_m: Annotated[float, Meta(gt=0.0, le=1e5)]
    nominal_mps: _Airspeed
    delta_max_mps: Annotated[float, Meta(ge=0.0, le=500.0)]
    airspeed_min_mps: _Airspeed
    airspeed_max_mps: _Airspeed
    turn_rate_max_radps: Annotated[float, Meta(gt=0.0, le=10.0)]
    heading_gain_per_s: Annotated[float, Meta(gt=0.0, le=100.0)]
    heading_capture: Literal["saturated", "loiter"]
    target_position_m: tuple[PositionM, PositionM]
    """Declared target position at mission time 0 (ENU m): the prior until a target sample arrives."""
    target_velocity_mps: tuple[VelocityMps, VelocityMps]
    wind_mps: tuple[VelocityMps, VelocityMps]
    """Wind the simulated plant flies in (truth, ENU m/s); the controller never reads it."""
    adaptive: bool
    bound_mps: Annotated[float, Meta(gt=0.0, le=100.0)]
    gamma: Annotated[float, Meta(gt=0.0, le=100.0)]
    kappa: Annotated[float, Meta(gt=0.0, lt=1.0)]
    mu_th_m2: Annotated[float, Meta(gt=0.0)]
    capture_tolerance_rad: Annotated[float, Meta(gt=0.0, lt=math.pi)]

    def __post_init__(self) -> None:
        self.feasibility_check()

    def feasibility_check(self) -> None:
        """Raise :class:`~protocol.feasibility.InfeasibleMission` on a hard CONTROL_SPEC §8 violation."""
        tvx, tvy = self.target_velocity_mps
        wx, wy = self.wind_mps
        assess(
            Limits(
                radius_m=self.radius_m,
                nominal_airspeed_mps=self.nominal_mps,
                airspeed_delta_max_mps=self.delta_max_mps,
                airspeed_min_mps=self.airspeed_min_mps,
                airspeed_max_mps=self.airspeed_max_mps,
                turn_rate_max_radps=self.turn_rate_max_radps,
            ),
            n_uavs=self.n_uavs,
            lumped_unknown_mps=(tvx - wx, tvy - wy),
            adaptive=self.adaptive,
            bound_mps=self.bound_mps,
            gamma=self.gamma,
            kappa=self.kappa,
            loiter_capture=self.heading_capture == "loiter",
        )


def control_params(spec: MissionSpec) -> ControlParams:
    """The controller parameters every UAV of ``spec`` flies with (CONTROL_SPEC §12 gains from the spec)."""
    a = spec.adaptive
    return ControlParams(
        architecture=spec.architecture,
        n_uavs=spec.n_uavs,
        radius_m=spec.standoff_radius_m,
        nominal_mps=spec.nominal_airspeed_mps,
        delta_max_mps=spec.airspeed_delta_max_mps,
        airspeed_min_mps=spec.airspeed_min_mps,
        airspeed_max_mps=spec.airspeed_max_mps,
        turn_rate_max_radps=spec.turn_rate_max_radps,
        heading_gain_per_s=spec.heading_gain_per_s,
        heading_capture=spec.heading_capture,
        target_position_m=spec.target.position_m,
        target_velocity_mps=spec.target.velocity_mps,
        wind_mps=spec.wind_mps,
        adaptive=a.enabled,
        bound_mps=a.bound_mps,
        gamma=a.gamma,
        kappa=a.kappa,
        mu_th_m2=spec.mu_th_m2,
        capture_tolerance_rad=a.capture_tolerance_rad,
    )
