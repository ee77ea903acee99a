"""Benchmark of the offline closed loop (issue: sim_core). Prints one JSON object.

Measures vehicle-steps per second of the full closed loop (all laws + RK4, one step = four
evaluations) on the vectorised numpy path and on the plain per-UAV Python loop (the
baseline), the real-time factor of ``paper-4uav-ring`` at dt = 0.05, and a 100-run Monte
Carlo batch against one run. Not a test: numbers on a 2-core machine are noisy (±30 %).

The ``simulator`` section (issue 16 target 4, :func:`simulator_section`) times ``simulate()`` of
the paper ring on every backend against a plain-Python per-UAV RK4 loop of the guidance and
heading laws alone (:func:`plain_python_rk4`), in alternating rounds of the same run (the
baseline first in even rounds, last in odd ones), and reports the speed-up per round (median and
worst: both timings of a round see the same load) beside the ratio of the medians, with the
numba compile and cache-load times, bench/calibrate.py's calibration, the date and the load
average, and Monte Carlo vehicle-steps/s; ``--simulator`` runs that section only.

    python bench/sim.py [--quick] [--simulator] [--repeats N]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import UTC, datetime
from functools import partial

import numpy as np
from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)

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
from sim_core.simulate import numba_available, simulate
from skyring.offline import simulate_spec, spec_draw_initial_states, spec_initial_state, spec_loop_params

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


def batch_throughput(budget_s: float) -> dict[str, object]:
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


# --- simulator section (issue 16 target 4) -------------------------------------------------


def plain_python_rk4(
    states: list[tuple[float, float, float]], steps: int, p: LoopParams, dt: float = 0.05
) -> tuple[float, float]:
    """The issue's baseline: a plain-Python per-UAV RK4 loop of the guidance and heading laws alone.

    Per UAV (x, y, psi) around a fixed target at the origin, speed v0: psi_d = theta - phi + pi
    (phi = 2 atan(rd/r), CONTROL_SPEC §3-§4), its exact rate, u2 = sat(-k wrap(psi - psi_d) +
    psi_d_dot) (§6), unicycle (§2). No spacing law, no adaptation, no airspeed limits, no
    metrics, no recording. Returns (wall s, process CPU s) for ``steps`` steps of every UAV.

    Written as a careful Python programmer would, so the ratio is not flattered: ``math``
    functions on floats (no numpy per-call overhead), parameters hoisted into locals, one
    function call per law evaluation returning a tuple, the state in plain lists, updated in place.
    """
    rd, v0, k, wmax = p.radius_m, p.nominal_mps, p.heading_gain_per_s, p.turn_rate_max_radps
    two_pi, h = 2.0 * math.pi, 0.5 * dt

    def rates(x: float, y: float, psi: float) -> tuple[float, float, float]:
        r2 = x * x + y * y
        r = math.sqrt(r2)
        psi_d = math.atan2(y, x) - 2.0 * math.atan(rd / r) + math.pi
        xd, yd = v0 * math.cos(psi), v0 * math.sin(psi)
        psi_d_dot = ((x * yd - y * xd) + (x * xd + y * yd) * (2.0 * rd * r / (r2 + rd * rd))) / r2
        e = psi - psi_d
        e -= two_pi * math.floor((e + math.pi) / two_pi)
        return xd, yd, min(max(-k * e + psi_d_dot, -wmax), wmax)

    fleet_state = [list(s) for s in states]
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        for st in fleet_state:
            x, y, psi = st
            a1, b1, c1 = rates(x, y, psi)
            a2, b2, c2 = rates(x + h * a1, y + h * b1, psi + h * c1)
            a3, b3, c3 = rates(x + h * a2, y + h * b2, psi + h * c2)
            a4, b4, c4 = rates(x + dt * a3, y + dt * b3, psi + dt * c3)
            st[0] = x + dt / 6.0 * (a1 + 2.0 * (a2 + a3) + a4)
            st[1] = y + dt / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)
            st[2] = psi + dt / 6.0 * (c1 + 2.0 * (c2 + c3) + c4)
    return time.perf_counter() - t0, time.process_time() - c0


def _stats(samples: list[float]) -> dict[str, float]:
    return {"median": round(statistics.median(samples), 3), "worst": round(max(samples), 3)}


_JIT_PROBE = """
import json, time
t0 = time.perf_counter()
from protocol.presets import load_preset
from skyring.offline import simulate_spec
spec = load_preset("paper-4uav-ring")
t1 = time.perf_counter()
simulate_spec(spec, duration_s=0.05, backend="numba", record=False)
print(json.dumps({"imports_s": t1 - t0, "first_call_s": time.perf_counter() - t1}))
"""


def jit_times() -> dict[str, object]:
    """Cold compile (empty numba cache) and warm start (second process, cache present), fresh processes."""
    out: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold_compile", "cached_start"):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-c", _JIT_PROBE], capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                return {"error": proc.stderr.strip().splitlines()[-1:]}
            probe = json.loads(proc.stdout)
            out[label] = {
                "first_call_s": round(probe["first_call_s"], 3),
                "imports_s": round(probe["imports_s"], 3),
                "process_wall_s": round(wall, 3),
            }
    return out


def _paper_ring_us(backend: str, mission_s: float, record: bool = False, calls: int = 1) -> tuple[float, float]:
    """(wall µs, process CPU µs) per UAV-step of ``calls`` back-to-back ``simulate()`` runs of the
    paper ring, each ``mission_s`` long, so per-call costs (mode set-up, metrics, result) count in full."""
    ring = load_preset("paper-4uav-ring")
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(calls):
        simulate_spec(ring, duration_s=mission_s, dt_s=0.05, record=record, backend=backend)  # type: ignore[arg-type]
    per = 1e6 / (calls * ring.n_uavs * round(mission_s / 0.05))
    return (time.perf_counter() - t0) * per, (time.process_time() - c0) * per


def _vehicle_steps_per_s(backend: str, n: int, runs: int, mission_s: float) -> float:
    if runs == 1:
        p, y = fleet(n, "ring")
        s0: np.ndarray = np.stack([y[0], y[1], y[2]], axis=-1)
    else:
        spec = load_preset("paper-4uav-ring")
        p, s0 = spec_loop_params(spec), spec_draw_initial_states(spec, runs, seed=0)
    t0 = time.perf_counter()
    simulate(p, s0, duration_s=mission_s, dt_s=0.05, record=False, backend=backend)  # type: ignore[arg-type]
    return n * runs * round(mission_s / 0.05) / (time.perf_counter() - t0)


def simulator_section(*, quick: bool, repeats: int = 3) -> dict[str, object]:
    """Issue 16 target 4: simulate() of the paper ring vs the plain-Python baseline, same run."""
    have_numba = numba_available()
    backends = ["numba", "scalar", "numpy"] if have_numba else ["scalar", "numpy"]
    section: dict[str, object] = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "numba": importlib.metadata.version("numba") if have_numba else None,
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "calibration": calibration(),
        "repeats": repeats,
    }
    if have_numba:
        section["jit"] = jit_times()
        _paper_ring_us("numba", 1.0)  # compiled or loaded from the cache, outside the timings
    mission = 100.0 if quick else 1000.0
    ring = load_preset("paper-4uav-ring")
    states = [tuple(map(float, s)) for s in spec_initial_state(ring)]
    p = spec_loop_params(ring)
    steps = round(mission / 0.05)
    # simulate() runs of the same mission as the baseline; the compiled one is ~7x faster, so 8
    # back-to-back calls make its timing about as long as the baseline's (both see the same load
    # bursts, not a 0.05 s window of one); numpy, ~30x slower, runs a quarter mission
    missions = {"numba": mission, "scalar": mission, "numpy": mission / 4}
    calls = {"numba": 8, "scalar": 1, "numpy": 1}
    labels = ["plain", *backends, *(["numba_recording_series"] if have_numba else [])]
    wall: dict[str, list[float]] = {k: [] for k in labels}  # µs per UAV-step, one entry per round
    cpu: dict[str, list[float]] = {k: [] for k in labels}
    for i in range(repeats):  # alternating rounds: the baseline first in even rounds, last in odd ones
        for what in labels if i % 2 == 0 else labels[::-1]:
            if what == "plain":
                w, c = (x / (len(states) * steps) * 1e6 for x in plain_python_rk4(states, steps, p))  # type: ignore[arg-type]
            else:
                b = "numba" if what == "numba_recording_series" else what
                w, c = _paper_ring_us(b, missions[b], record=what != b, calls=calls[b])
            wall[what].append(w)
            cpu[what].append(c)

    def per_round(times: dict[str, list[float]], what: str) -> dict[str, object]:
        ratios = [b / u for b, u in zip(times["plain"], times[what], strict=True)]  # same round, same load
        return {
            "median": round(statistics.median(ratios), 2),
            "worst": round(min(ratios), 2),
            "rounds": [round(r, 2) for r in ratios],
        }

    rows: dict[str, object] = {}
    for what in labels[1:]:
        b = "numba" if what == "numba_recording_series" else what
        med = statistics.median(wall[what])
        rows[what] = {
            "mission_s": missions[b],
            "calls_per_round": calls[b],
            "us_per_uav_step": _stats(wall[what]),
            "speedup_per_round": per_round(wall, what),
            "speedup_vs_plain_python": round(statistics.median(wall["plain"]) / med, 2),
            "speedup_worst_pairing": round(min(wall["plain"]) / max(wall[what]), 2),
            "cpu_us_per_uav_step": _stats(cpu[what]),
            "cpu_speedup_per_round": per_round(cpu, what),
            "real_time_factor": round(1e6 / (med * ring.n_uavs) * 0.05, 1),
        }
    section["paper_4uav_ring"] = {
        "plain_python_mission_s": mission,
        "plain_python_guidance_heading_rk4_us_per_uav_step": _stats(wall["plain"]),
        "plain_python_cpu_us_per_uav_step": _stats(cpu["plain"]),
        "simulate": rows,
    }
    mc: dict[str, object] = {}
    cases = [("n4", 4, 1, 200.0 if quick else 1000.0), ("n100", 100, 1, 10.0 if quick else 100.0)]
    cases += [("n10000", 10_000, 1, 0.5 if quick else 2.0), ("batch1000_n4", 4, 1000, 2.0 if quick else 20.0)]
    for label, n, runs, secs in cases:
        per: dict[str, object] = {}
        for b in backends:
            if b == "scalar" and (runs > 1 or n > 100):
                continue
            dur = secs / 10 if b == "scalar" or (b == "numpy" and n * runs < 100) else secs
            vals = [_vehicle_steps_per_s(b, n, runs, dur) for _ in range(repeats)]
            per[b] = {"median": round(statistics.median(vals)), "worst": round(min(vals)), "mission_s": dur}
        mc[label] = {"n": n, "runs": runs, "vehicle_steps_per_s": per}
    section["monte_carlo"] = mc
    fast = per_round(wall, "numba") if have_numba else {"median": 0.0, "worst": 0.0}
    section["targets"] = {
        "simulate_ge_5x_plain_python_median": float(fast["median"]) >= 5,  # type: ignore[arg-type]
        "simulate_ge_5x_plain_python_every_round": float(fast["worst"]) >= 5,  # type: ignore[arg-type]
    }
    return section


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short budgets (smoke run)")
    ap.add_argument("--simulator", action="store_true", help="only the simulator section (issue 16 target 4)")
    ap.add_argument("--repeats", type=int, default=3, help="rounds of the simulator section (>= 3)")
    args = ap.parse_args()
    if args.repeats < 3:
        ap.error("--repeats must be >= 3 (median and worst of at least 3 runs)")
    budget = 0.3 if args.quick else 2.0
    result: dict[str, object] = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__},
    }
    result["simulator"] = simulator_section(quick=args.quick, repeats=args.repeats)
    if args.simulator:
        print(json.dumps(result, indent=2))
        return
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

    ring_rows: list[dict[str, float]] = loops["ring"]["rows"]  # type: ignore[assignment]
    ring1000 = next(r for r in ring_rows if r["n"] == 1000)
    ring10k = next(r for r in ring_rows if r["n"] == 10_000)
    result["targets"] = {
        "speedup_at_1000_ge_10x": ring1000["speedup_vs_per_uav_loop"] >= 10,
        "vehicle_steps_at_10000_ge_5M": ring10k["numpy_vehicle_steps_per_s"] >= 5e6,
        "real_time_factor_ge_300": result["paper_4uav_ring"]["real_time_factor"] >= 300,  # type: ignore[index]
        "monte_carlo_100_le_10x_one_run": result["monte_carlo_100_runs"]["ratio_to_one_run"] <= 10,  # type: ignore[index]
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
