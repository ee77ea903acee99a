"""Benchmark of the offline closed loop (issue: sim_core). Prints one JSON object.

Measures vehicle-steps per second of the full closed loop (all laws + RK4, one step = four
evaluations) on the vectorised numpy path and on the plain per-UAV Python loop (the
baseline), the real-time factor of ``paper-4uav-ring`` at dt = 0.05, and a 100-run Monte
Carlo batch against one run. Not a test: numbers on a 2-core machine are noisy (±30 %).

    python bench/sim.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from protocol.mission import MissionSpec
from protocol.presets import load_preset
from sim_core.closed_loop import (
    LoopMode,
    LoopOutputs,
    LoopParams,
    advance_mode,
    closed_loop_rates,
    initial_mode,
    state_rows,
    wrap_heading_state,
)
from sim_core.integrators import rk4_step
from sim_core.scalar_loop import scalar_rates
from skyring.offline import simulate_spec, spec_draw_initial_states, spec_loop_params

Rates = Callable[[float, np.ndarray, LoopMode, LoopParams], tuple[np.ndarray, LoopOutputs]]


def fleet(n: int, architecture: str, seed: int = 0) -> tuple[LoopParams, np.ndarray]:
    """n UAVs at random ranges 400–1200 m and headings, slots in CCW order."""
    rng = np.random.default_rng(seed)
    b = np.sort(rng.uniform(0, 2 * math.pi, n))
    r = rng.uniform(400, 1200, n)
    spec = MissionSpec.model_validate(
        {
            "architecture": architecture,
            "uavs": [
                {"id": f"u{i}", "position_m": [float(r[i] * math.cos(b[i])), float(r[i] * math.sin(b[i]))]}
                for i in range(n)
            ],
        }
    )
    p = spec_loop_params(spec)
    y = np.zeros((state_rows(p), n))
    y[0], y[1], y[2] = r * np.cos(b), r * np.sin(b), rng.uniform(-math.pi, math.pi, n)
    return p, y


def _with_mode(rates: Rates, p: LoopParams, mode: LoopMode, t: float, y: np.ndarray) -> tuple[np.ndarray, LoopOutputs]:
    return rates(t, y, mode, p)


def run_loop(rates: Rates, p: LoopParams, y: np.ndarray, steps: int, dt: float = 0.05) -> float:
    """Wall seconds for ``steps`` closed-loop steps (mode update + RK4), as simulate_spec() does them."""
    mode = initial_mode(0.0, y, p)
    t0 = time.perf_counter()
    k1, out = rates(0.0, y, mode, p)
    for k in range(steps):
        y, mode, changed = advance_mode(y, mode, out, p)
        if changed:
            k1, out = rates(k * dt, y, mode, p)
        y = wrap_heading_state(rk4_step(partial(_with_mode, rates, p, mode), k * dt, y, dt, k1))
        k1, out = rates((k + 1) * dt, y, mode, p)
    return time.perf_counter() - t0


def throughput(rates: Rates, n: int, architecture: str, budget_s: float) -> dict[str, float]:
    p, y = fleet(n, architecture)
    trial = max(run_loop(rates, p, y, 2), 1e-6) / 2
    steps = max(3, min(20_000, int(budget_s / trial)))
    wall = run_loop(rates, p, y, steps)
    return {"n": n, "steps": steps, "wall_s": round(wall, 4), "vehicle_steps_per_s": round(n * steps / wall)}


def batch_throughput(budget_s: float) -> dict[str, float]:
    spec = load_preset("paper-4uav-ring")
    states = spec_draw_initial_states(spec, 100, seed=0)
    t0 = time.perf_counter()
    simulate_spec(spec, duration_s=budget_s * 20, dt_s=0.05, initial_states=states, record=False)
    wall = time.perf_counter() - t0
    steps = round(budget_s * 20 / 0.05)
    return {
        "shape": [100, 4],
        "steps": steps,
        "wall_s": round(wall, 3),
        "vehicle_steps_per_s": round(400 * steps / wall),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short budgets (smoke run)")
    args = ap.parse_args()
    budget = 0.3 if args.quick else 2.0
    result: dict[str, object] = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__},
    }
    loops: dict[str, dict[str, object]] = {}
    for arch in ("ring", "chain"):
        rows = []
        for n in (4, 100, 1000, 10_000):
            vec = throughput(closed_loop_rates, n, arch, budget)
            base = throughput(scalar_rates, n, arch, budget if n <= 1000 else budget / 2)
            rows.append(
                {
                    "n": n,
                    "numpy_vehicle_steps_per_s": vec["vehicle_steps_per_s"],
                    "per_uav_loop_vehicle_steps_per_s": base["vehicle_steps_per_s"],
                    "speedup_vs_per_uav_loop": round(vec["vehicle_steps_per_s"] / base["vehicle_steps_per_s"], 2),
                }
            )
        loops[arch] = {"rows": rows}
    result["closed_loop"] = loops
    result["batch_100x4"] = batch_throughput(budget)

    ring = load_preset("paper-4uav-ring")
    t0 = time.perf_counter()
    one = simulate_spec(ring, duration_s=1000.0, dt_s=0.05, record=False)
    one_wall = time.perf_counter() - t0
    result["paper_4uav_ring"] = {
        "backend": one.backend,
        "mission_s": 1000.0,
        "wall_s": round(one_wall, 3),
        "real_time_factor": round(1000.0 / one_wall, 1),
    }
    moving = load_preset("paper-2uav-moving")
    t0 = time.perf_counter()
    simulate_spec(moving, duration_s=1000.0, dt_s=0.05, record=False)
    result["paper_2uav_moving_adaptive"] = {"real_time_factor": round(1000.0 / (time.perf_counter() - t0), 1)}

    states = spec_draw_initial_states(ring, 100, seed=1)
    t0 = time.perf_counter()
    simulate_spec(ring, duration_s=1000.0, dt_s=0.05, initial_states=states, record=False)
    mc_wall = time.perf_counter() - t0
    result["monte_carlo_100_runs"] = {"wall_s": round(mc_wall, 3), "ratio_to_one_run": round(mc_wall / one_wall, 2)}

    ring1000 = next(r for r in loops["ring"]["rows"] if r["n"] == 1000)  # type: ignore[index]
    ring10k = next(r for r in loops["ring"]["rows"] if r["n"] == 10_000)  # type: ignore[index]
    result["targets"] = {
        "speedup_at_1000_ge_10x": ring1000["speedup_vs_per_uav_loop"] >= 10,
        "vehicle_steps_at_10000_ge_5M": ring10k["numpy_vehicle_steps_per_s"] >= 5e6,
        "real_time_factor_ge_300": result["paper_4uav_ring"]["real_time_factor"] >= 300,  # type: ignore[index]
        "monte_carlo_100_le_10x_one_run": result["monte_carlo_100_runs"]["ratio_to_one_run"] <= 10,  # type: ignore[index]
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
