"""``skyring sim``: run a MissionSpec offline (DESIGN §8 contract).

``skyring sim SPEC.json | --preset NAME [--duration S] [--dt S] [--json] [--out DIR]
[--monte-carlo N --seed S]``. With ``--json`` stdout carries exactly one JSON object.
Invalid specs exit 2 with one line naming the field path or the violated condition.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from protocol.errors import one_line, path_or_root
from protocol.feasibility import InfeasibleMission
from protocol.mission import MissionSpec
from protocol.presets import PRESET_DURATION_S, load_preset, preset_names
from skyring.offline import SpecRun, simulate_spec, spec_draw_initial_states
from skyring.report import metrics_payload
from skyring.runtime import positive_float

DEFAULT_DURATION_S = 1000.0


def _positive_int(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if x < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return x


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="run a mission offline (no network) and report DESIGN §8 metrics")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("spec", nargs="?", type=Path, help="MissionSpec JSON file")
    src.add_argument("--preset", choices=preset_names(), help="a shipped scenario")
    p.add_argument("--duration", type=positive_float, help="mission seconds (default per preset, else 1000)")
    p.add_argument("--dt", type=positive_float, default=0.05, help="RK4 step, s (default 0.05)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--out", type=Path, help="write PNG figures and CSV time series here")
    p.add_argument("--monte-carlo", type=_positive_int, metavar="N", help="N runs as one vectorised batch")
    p.add_argument("--seed", type=int, default=0, help="Monte Carlo seed (default 0)")


def _fail(msg: str) -> int:
    sys.stderr.write(f"skyring sim: error: {msg}\n")
    return 2


def load_spec(args: argparse.Namespace) -> MissionSpec:
    """The spec from --preset or the JSON file (raises ValueError/ValidationError/OSError)."""
    if args.preset:
        return load_preset(args.preset)
    path: Path = args.spec
    return MissionSpec.model_validate_json(path.read_bytes())


class _Progress:
    """A rich progress bar on stderr, shown only for runs longer than a second."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.t0 = time.monotonic()
        self.bar: Any = None
        self.task: Any = None

    def __call__(self, frac: float) -> None:
        if self.bar is None:
            if time.monotonic() - self.t0 < 1.0 or frac >= 1.0:
                return
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TimeRemainingColumn

            self.bar = Progress(
                "[progress.description]{task.description}",
                BarColumn(),
                "{task.percentage:>3.0f}%",
                TimeRemainingColumn(),
                console=Console(stderr=True),
                transient=True,
            )
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=1.0)
        self.bar.update(self.task, completed=frac)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def result_json(res: SpecRun) -> dict[str, Any]:
    """The DESIGN §8 object for a single run, plus ``slot_order`` and per-UAV estimates."""
    out = res.final_outputs
    return metrics_payload(
        res.metrics[0],
        res.slot_ids,
        final_radius_m=out.range_m.tolist(),
        final_airspeed_mps=out.airspeed_mps.tolist(),
        estimate_mps=list(zip(out.estimate_x_mps.tolist(), out.estimate_y_mps.tolist(), strict=True)),
    )


def run(args: argparse.Namespace) -> int:
    try:
        spec = load_spec(args)
    except ValidationError as e:
        return _fail(one_line(e, label=path_or_root))
    except InfeasibleMission as e:
        return _fail(str(e))
    except OSError as e:
        return _fail(f"cannot read {args.spec}: {e.strerror or e}")
    except (ValueError, KeyError) as e:
        return _fail(str(e))
    for w in spec.feasibility().warnings:
        sys.stderr.write(f"skyring sim: warning: {w}\n")
    duration = args.duration or PRESET_DURATION_S.get(args.preset or "", DEFAULT_DURATION_S)
    if args.dt > min(1.0, duration):
        return _fail(f"--dt {args.dt} s must be <= min(1 s, --duration)")
    prog = _Progress(spec.name)
    try:
        if args.monte_carlo:
            from sim_core.montecarlo import summarise

            states = spec_draw_initial_states(spec, args.monte_carlo, seed=args.seed)
            res = simulate_spec(
                spec, duration_s=duration, dt_s=args.dt, initial_states=states, record=False, progress=prog
            )
            payload: dict[str, Any] = summarise(res.metrics)
        else:
            res = simulate_spec(spec, duration_s=duration, dt_s=args.dt, record=args.out is not None, progress=prog)
            payload = result_json(res)
    finally:
        prog.close()
    if args.out is not None and not args.monte_carlo:
        from skyring.figures import write_outputs

        try:
            written = write_outputs(res, args.out)
        except OSError as e:
            return _fail(f"cannot write to {args.out}: {e.strerror or e}")
        if not args.json:
            for path in written:
                sys.stderr.write(f"wrote {path}\n")
    if args.json:
        sys.stdout.write(json.dumps(payload) + "\n")
    else:
        _print_human(payload)
    return 0


def _print_human(payload: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(show_header=False, box=None)
    for k, v in payload.items():
        if k != "per_uav":
            table.add_row(k, json.dumps(v))
    Console().print(table)
    for u in payload.get("per_uav", []):
        Console().print(
            f"  {u['id']}: r = {u['final_radius_m']:.3f} m, v = {u['final_airspeed_mps']:.3f} m/s, "
            f"T_hat = ({u['estimate_mps'][0]:.3f}, {u['estimate_mps'][1]:.3f}) m/s"
        )
