"""A MissionSpec through the offline simulator (DESIGN §8): the spec → numerics conversion.

``sim_core`` takes plain numbers (DESIGN §2); this caller-side module turns a
:class:`~protocol.mission.MissionSpec` into them and back: :func:`spec_loop_params` (the
controller's parameters of :func:`protocol.control.control_params` as ``LoopParams``, plus the
wind truth), :func:`spec_initial_state` (slot order), :func:`spec_draw_initial_states` (a
Monte Carlo batch) and :func:`simulate_spec`, whose :class:`SpecRun` is a
:class:`~sim_core.simulate.SimResult` that remembers its spec (the figures and reports read it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.control import control_params
from protocol.mission import MissionSpec, initial_states, listed_states, slot_ids, slot_order
from sim_core.closed_loop import LoopParams, loop_params
from sim_core.montecarlo import draw_initial_states
from sim_core.simulate import Backend, SimResult, simulate

__all__ = ["SpecRun", "simulate_spec", "spec_draw_initial_states", "spec_initial_state", "spec_loop_params"]

F64 = NDArray[np.float64]


def spec_loop_params(spec: MissionSpec) -> LoopParams:
    """The closed-loop parameters of a spec: what every agent is assigned, theta_d = 2 pi / n."""
    return loop_params(control_params(spec), spacing_rad=spec.spacing_rad)


def spec_initial_state(spec: MissionSpec) -> F64:
    """(n, 3) array of (x m, y m, heading rad) in slot order."""
    return np.array(initial_states(spec), dtype=np.float64).reshape(spec.n_uavs, 3)


def spec_draw_initial_states(spec: MissionSpec, runs: int, *, seed: int) -> F64:
    """(runs, n, 3) Monte Carlo initial states of a spec (:func:`sim_core.montecarlo.draw_initial_states`)."""
    return draw_initial_states(
        listed_states(spec),
        runs,
        seed=seed,
        target_position_m=spec.target.position_m,
        slot_order=slot_order(spec),
        ccw=spec.ordering == "ccw",
    )


@dataclass(kw_only=True)
class SpecRun(SimResult):
    """A :class:`~sim_core.simulate.SimResult` of a spec, with the spec it ran."""

    spec: MissionSpec


def simulate_spec(
    spec: MissionSpec,
    *,
    duration_s: float,
    dt_s: float = 0.05,
    initial_states: F64 | None = None,
    record: bool = True,
    record_every: int = 1,
    backend: Backend = "auto",
    progress: Callable[[float], None] | None = None,
) -> SpecRun:
    """Run ``spec`` offline (:func:`sim_core.simulate.simulate`); ``initial_states`` (``(*batch, n, 3)``,
    slot order) overrides the spec's, e.g. for a Monte Carlo batch."""
    res = simulate(
        spec_loop_params(spec),
        spec_initial_state(spec) if initial_states is None else initial_states,
        duration_s=duration_s,
        dt_s=dt_s,
        slot_ids=slot_ids(spec),
        record=record,
        record_every=record_every,
        backend=backend,
        progress=progress,
    )
    return SpecRun(**{f: getattr(res, f) for f in SimResult.__dataclass_fields__}, spec=spec)
