"""``skyring swarm``: the whole formation as local processes, no ground station.

``skyring swarm SPEC.json | --preset NAME [--hosts H] [--time-scale S] [--duration S] [--json]
[--connect ENDPOINT]``: opens a router on a free loopback port (unless ``--connect``), starts the
target and H agent hosts, assigns the spec directly and runs for ``--duration`` mission seconds
or until Ctrl-C, with a live status line on stderr. ``--json`` prints the ``skyring sim --json``
metrics computed from the states the agents published. The bus is authenticated (a password
per process, issued per run; ``--credentials-dir`` for a ``--connect`` router that knows
them); ``--insecure-bus`` opts out (docs/operations.md, bus security).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from protocol import validate_endpoint
from protocol.errors import one_line, path_or_root
from protocol.mission import MissionSpec
from protocol.presets import PRESET_DURATION_S, load_preset, preset_names
from skyring.report import metrics_payload
from skyring.runtime import fail, on_shutdown, positive_float


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="run a formation as agent processes over Zenoh (no ground station)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("spec", nargs="?", type=Path, help="MissionSpec JSON file")
    src.add_argument("--preset", choices=preset_names())
    p.add_argument("--hosts", type=int, default=2, help="agent-host processes (default 2)")
    p.add_argument("--time-scale", type=positive_float, default=10.0, help="mission seconds per wall second")
    p.add_argument("--duration", type=positive_float, help="mission seconds (default per preset, else 1000)")
    p.add_argument("--json", action="store_true", help="print the metrics object on stdout")
    p.add_argument("--connect", help="use this Zenoh router instead of opening one")
    p.add_argument("--prefix", default="skyring")
    p.add_argument(
        "--credentials-dir",
        type=Path,
        help="issued bus credentials (swarm.json, target.json, host-N.json) known to the --connect router",
    )
    p.add_argument("--insecure-bus", action="store_true", help="run the bus without authentication (logs a warning)")


def _status(swarm: Any, spec: MissionSpec) -> str:
    latest = swarm.observer.latest() if swarm.observer else {}
    alive = sum(1 for v in swarm.observer.alive.values() if v) if swarm.observer else 0
    r_err = [abs(s.range_m - spec.standoff_radius_m) for s in latest.values() if s.range_m is not None]
    degraded = sum(1 for s in latest.values() if s.degraded)
    r_txt = f"{max(r_err):8.2f} m" if r_err else "     n/a"
    return (
        f"t = {swarm.mission_time():7.1f} s | max |r - rd| {r_txt} | alive {alive}/{spec.n_uavs} | degraded {degraded}"
    )


def run(args: argparse.Namespace) -> int:
    try:
        spec = load_preset(args.preset) if args.preset else MissionSpec.model_validate_json(args.spec.read_bytes())
        if args.connect:
            validate_endpoint(args.connect)
    except ValidationError as e:
        return fail("swarm", one_line(e, label=path_or_root))
    except (OSError, ValueError, KeyError) as e:
        return fail("swarm", str(e))
    duration = args.duration or PRESET_DURATION_S.get(args.preset or "", 1000.0)
    from rich.console import Console
    from rich.live import Live

    from uav_agent.swarm import Swarm, metrics_from_states

    if args.insecure_bus:
        sys.stderr.write("skyring swarm: warning: the Zenoh bus is unauthenticated (--insecure-bus)\n")
    try:
        swarm = Swarm(
            spec,
            hosts=args.hosts,
            time_scale=args.time_scale,
            connect=args.connect,
            prefix=args.prefix,
            auth=not args.insecure_bus,
            credentials_dir=args.credentials_dir,
        )
    except ValueError as e:
        return fail("swarm", str(e))
    stop = threading.Event()
    on_shutdown(stop.set)
    console = Console(stderr=True)
    with swarm:
        try:
            swarm.start()
        except RuntimeError as e:
            return fail("swarm", str(e))
        with Live(console=console, transient=True, refresh_per_second=4) as live:
            swarm.run_until(duration, stop=stop, tick=lambda: live.update(_status(swarm, spec)))
        console.print(_status(swarm, spec))
        assert swarm.observer is not None
        with swarm.observer.lock:
            states = {k: list(v) for k, v in swarm.observer.states.items()}
    try:
        sm = metrics_from_states(spec, states, mission_id=swarm.mission_id)
    except ValueError as e:
        return fail("swarm", str(e))
    payload = metrics_payload(
        sm.metrics,
        sm.slot_ids,
        final_radius_m=sm.final_radius_m,
        final_airspeed_mps=sm.final_airspeed_mps,
        estimate_mps=sm.estimate_mps,
    )
    if args.json:
        sys.stdout.write(json.dumps(payload) + "\n")
    else:
        for k, v in payload.items():
            if k != "per_uav":
                console.print(f"{k:28s} {json.dumps(v)}", highlight=False)
    return 0
