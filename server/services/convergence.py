"""The predicted spacing convergence of a MissionSpec (:mod:`sim_core.convergence`; docs/control_laws.md).

:func:`predicted_convergence` is what ``POST /api/v1/feasibility`` answers as
``predicted_convergence``: the formation's slowest spacing mode (the graph Laplacian's smallest
nonzero eigenvalue and the gains), the time to reach the circle, the spacing time after it and
their sum, from the spec's start positions in slot order. The derivation holds for a stationary
target; ``stationary_target`` says whether the spec's is (a moving target or wind makes it a rough
guide only). Times in s, rates in 1/s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocol.mission import MissionSpec, initial_states
from sim_core.convergence import predict_convergence

__all__ = ["predicted_convergence"]


def predicted_convergence(spec: MissionSpec) -> dict[str, Any] | None:
    """The prediction for ``spec`` (module docstring); None for a single UAV (no spacing)."""
    if spec.n_uavs < 2:
        return None
    start = np.array(initial_states(spec), dtype=np.float64).reshape(spec.n_uavs, 3)
    pred = predict_convergence(
        spec.architecture,
        start[:, :2],
        target_m=(float(spec.target.position_m[0]), float(spec.target.position_m[1])),
        radius_m=spec.standoff_radius_m,
        nominal_airspeed_mps=spec.nominal_airspeed_mps,
        airspeed_delta_max_mps=spec.airspeed_delta_max_mps,
        spacing_rad=spec.spacing_rad,
    )
    still = tuple(spec.target.velocity_mps) == (0.0, 0.0) and tuple(spec.wind_mps) == (0.0, 0.0)
    return {**pred.as_dict(), "stationary_target": still}
