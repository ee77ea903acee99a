"""Trajectory regression check: full trajectories of the shipped presets, saved or compared.

Refactors of the control laws must not move a single trajectory. This records, for every
preset (protocol.presets) and the seed-numbered ring, the full offline time series on both
the per-UAV scalar path, the vectorised numpy path and the compiled numba kernel (when numba
is installed), a 6-run Monte Carlo batch (shape (6, n)) on the numpy path and on the kernel,
and the agents' own stepping (uav_agent.engine in-process, neighbour and
target samples exchanged every tick, then a ``return`` to home), and compares two recordings
to a tolerance (default 1e-9 m / rad / m/s).

    PYTHONPATH=<old tree> python bench/trajectory_check.py save /tmp/base.npz
    PYTHONPATH=<new tree> python bench/trajectory_check.py compare /tmp/base.npz

Prints one JSON object; ``compare`` exits 1 when
any array differs by more than the tolerance or the sets of arrays differ. A recording made
before a backend existed holds no arrays of it: those are compared with the numpy path's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from numpy.typing import NDArray

from protocol import Command
from protocol.mission import MissionSpec
from protocol.presets import PRESET_DURATION_S, load_preset, preset_names
from sim_core.simulate import numba_available
from skyring.offline import simulate_spec, spec_initial_state
from uav_agent.engine import EngineConfig, EngineStats, advance
from uav_agent.swarm import plan_assignments
from uav_agent.vehicle import Sample, Vehicle

F64 = NDArray[np.float64]
SERIES = ("x_m", "y_m", "heading_rad", "airspeed_mps", "turn_rate_radps", "estimate_x_mps", "estimate_y_mps")
AGENT_TRACK_S = 300.0
AGENT_RETURN_S = 120.0


def _specs() -> dict[str, MissionSpec]:
    specs = {name: load_preset(name) for name in preset_names()}
    seed = load_preset("paper-4uav-ring").model_dump()
    seed["ordering"] = "as_listed"
    specs["seed-numbered-ring"] = MissionSpec.model_validate(seed)
    return specs


def _offline(name: str, spec: MissionSpec, out: dict[str, F64]) -> None:
    duration = PRESET_DURATION_S.get(name, 1000.0)
    compiled = ("numba",) if numba_available() else ()
    for backend in ("scalar", "numpy", *compiled):
        res = simulate_spec(spec, duration_s=duration, dt_s=0.05, backend=backend)
        assert res.series is not None
        for key in SERIES:
            out[f"sim/{name}/{backend}/{key}"] = np.asarray(getattr(res.series, key))
    rng = np.random.default_rng(5)
    s0 = np.repeat(spec_initial_state(spec)[None], 6, axis=0)
    s0[1:, :, :2] *= rng.uniform(0.6, 1.4, (5, spec.n_uavs, 1))
    s0[1:, :, 2] += rng.uniform(-np.pi, np.pi, (5, spec.n_uavs))
    for backend, prefix in (("numpy", "mc"), *((b, f"mc-{b}") for b in compiled)):
        res = simulate_spec(
            spec,
            duration_s=min(duration, 600.0),
            dt_s=0.05,
            initial_states=s0,
            record=True,
            backend=backend,  # type: ignore[arg-type]
        )
        assert res.series is not None
        for key in SERIES:
            out[f"{prefix}/{name}/{key}"] = np.asarray(getattr(res.series, key))


def _cmd(op: str) -> Command:
    return Command(op=op, command_id=op, stamp_ns=time.time_ns(), t_s=0.0)  # type: ignore[arg-type]


def _agents(name: str, spec: MissionSpec, out: dict[str, F64]) -> None:
    """The engine flies the spec from its start states, every vehicle hearing every other each tick."""
    cfg = EngineConfig()
    vs: list[Vehicle] = []
    for uid, cmd in plan_assignments(spec, mission_id="m", t0_ns=0, time_scale=1.0, target_id="t"):
        u = next(u for u in spec.uavs if u.id == uid)
        v = Vehicle(uid, u.position_m[0], u.position_m[1], u.heading_rad, parked=True)
        v.handle(cmd, 0, dt_s=cfg.control_dt_s)
        v.handle(_cmd("start"), 0, dt_s=cfg.control_dt_s)
        vs.append(v)
    (px, py), (tvx, tvy) = spec.target.position_m, spec.target.velocity_mps
    stats = EngineStats()
    rows: list[list[float]] = []
    steps = round((AGENT_TRACK_S + AGENT_RETURN_S) / cfg.control_dt_s)
    for k in range(1, steps + 1):
        t = k * cfg.control_dt_s
        if k == round(AGENT_TRACK_S / cfg.control_dt_s):
            for v in vs:
                v.handle(_cmd("return"), 0, dt_s=cfg.control_dt_s)
        advance(vs, round(t * 1e9), t, cfg, stats, lambda _: None)
        for v in vs:
            v.target = Sample(px + tvx * v.t_s, py + tvy * v.t_s, tvx, tvy, v.t_s, k, received_mono_s=t)
            for w in vs:
                if w is not v:
                    vx, vy = w.airspeed_mps * np.cos(w.heading_rad), w.airspeed_mps * np.sin(w.heading_rad)
                    v.neighbours[w.uav_id] = Sample(w.x_m, w.y_m, float(vx), float(vy), w.t_s, k, received_mono_s=t)
        rows.append([x for v in vs for x in (v.x_m, v.y_m, v.heading_rad, v.airspeed_mps, v.turn_rate_radps)])
    out[f"agents/{name}"] = np.array(rows)


def record() -> dict[str, F64]:
    out: dict[str, F64] = {}
    for name, spec in _specs().items():
        _offline(name, spec, out)
        if name != "single-uav-800":
            _agents(name, spec, out)
    return out


def _reference_key(key: str) -> str:
    """The numpy path's array that a compiled-kernel array is held to when the recording has none."""
    return key.replace("/numba/", "/numpy/").replace("mc-numba/", "mc/")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("action", choices=("save", "compare"))
    ap.add_argument("path")
    ap.add_argument("--tolerance", type=float, default=1e-9)
    a = ap.parse_args()
    t0 = time.perf_counter()
    now = record()
    if a.action == "save":
        np.savez_compressed(a.path, **now)  # type: ignore[arg-type]
        print(json.dumps({"saved": a.path, "arrays": len(now), "wall_s": round(time.perf_counter() - t0, 1)}))
        return 0
    base = dict(np.load(a.path))
    worst: dict[str, float] = {}
    for key in sorted(set(base) | set(now)):
        ref = key if key in base else _reference_key(key)
        if ref not in base or key not in now or base[ref].shape != now[key].shape:
            worst[key] = float("inf")
            continue
        worst[key] = float(np.max(np.abs(base[ref] - now[key]), initial=0.0))
    max_diff = max(worst.values(), default=0.0)
    bad = {k: d for k, d in worst.items() if not d <= a.tolerance}
    print(
        json.dumps(
            {
                "arrays": len(worst),
                "max_abs_diff": max_diff,
                "worst": max(worst, key=lambda k: worst[k]) if worst else None,
                "over_tolerance": bad,
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
