"""The predicted spacing convergence of a MissionSpec (:mod:`sim_core.convergence`; docs/control_laws.md).

:func:`predicted_convergence` is what ``POST /api/v1/feasibility`` answers as
``predicted_convergence``: the formation's slowest spacing mode (the graph Laplacian's smallest
nonzero eigenvalue and the gains), the time to reach the circle, the spacing time after it and
their sum, from the spec's start positions in slot order. The derivation holds for a stationary
target; ``stationary_target`` says whether the spec's is (a moving target or wind makes it a rough
guide only). Times in s, rates in 1/s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from protocol.mission import MissionSpec, initial_states
from sim_core.convergence import predict_convergence

__all__ = ["predicted_convergence"]


def predicted_convergence(
    spec: MissionSpec,
    *,
    positions_m: Sequence[tuple[float, float]] | None = None,
    target_m: tuple[float, float] | None = None,
) -> dict[str, Any] | None:
    """The prediction for ``spec`` (module docstring); None for a single UAV (no spacing).

    ``positions_m`` (ENU m, slot order) and ``target_m`` replace the spec's start positions and
    its target's: a running formation's prediction from now (times counted from then).
    """
    if spec.n_uavs < 2:
        return None
    if positions_m is None:
        start = np.array(initial_states(spec), dtype=np.float64).reshape(spec.n_uavs, 3)[:, :2]
    else:
        start = np.array(positions_m, dtype=np.float64).reshape(spec.n_uavs, 2)
    t = spec.target
    pred = predict_convergence(
        spec.architecture,
        start,
        target_m=(float(t.position_m[0]), float(t.position_m[1])) if target_m is None else target_m,
        radius_m=spec.standoff_radius_m,
        nominal_airspeed_mps=spec.nominal_airspeed_mps,
        airspeed_delta_max_mps=spec.airspeed_delta_max_mps,
        spacing_rad=spec.spacing_rad,
    )
    still = tuple(t.velocity_mps) == (0.0, 0.0) and tuple(spec.wind_mps) == (0.0, 0.0)
    return {**pred.as_dict(), "stationary_target": still}
