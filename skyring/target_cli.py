"""``skyring target``: publish a simulated constant-velocity target track over Zenoh."""

from __future__ import annotations

import argparse
import time
from typing import Any

from protocol import DEFAULT_ROUTER_ENDPOINT, Keys, add_zenoh_arguments, validate_id
from protocol.zenoh_config import build_config, bus_credentials_from_args
from skyring.runtime import fail, on_shutdown, positive_float, vec2


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="publish a simulated target track")
    p.add_argument("--id", required=True, help="target id")
    p.add_argument("--position", type=vec2, default=(0.0, 0.0), help="X,Y at mission time 0 (m, ENU)")
    p.add_argument("--velocity", type=vec2, default=(0.0, 0.0), help="VX,VY (m/s, ENU)")
    p.add_argument("--t0-ns", type=int, help="mission epoch, UNIX ns (default: now)")
    p.add_argument("--time-scale", type=positive_float, default=1.0)
    p.add_argument("--rate-hz", type=positive_float, default=10.0, help="publish rate, mission time")
    p.add_argument("--prefix", default="skyring")
    p.add_argument("--duration", type=positive_float, help="stop after this many wall seconds")
    add_zenoh_arguments(p)


def run(args: argparse.Namespace) -> int:
    try:
        validate_id(args.id, what="target id")
        keys = Keys(args.prefix)
        conf = build_config(
            mode=args.mode or "peer",
            connect=args.connect or ([] if args.zenoh_config else [DEFAULT_ROUTER_ENDPOINT]),
            listen=args.listen,
            config_file=args.zenoh_config,
            credentials=bus_credentials_from_args(args, who="target"),
        )
        if args.t0_ns is not None and args.t0_ns < 0:
            raise ValueError(f"--t0-ns must be >= 0, got {args.t0_ns}")
    except (OSError, ValueError) as e:
        return fail("target", str(e))
    import threading

    import zenoh

    from uav_agent.target import TargetSimulator

    session = zenoh.open(conf)
    try:
        sim = TargetSimulator(
            session,
            args.id,
            position_m=args.position,
            velocity_mps=args.velocity,
            t0_ns=args.t0_ns if args.t0_ns is not None else time.time_ns(),
            time_scale=args.time_scale,
            rate_hz=args.rate_hz,
            keys=keys,
        )
    except ValueError as e:
        session.close()  # type: ignore[no-untyped-call]
        return fail("target", str(e))
    on_shutdown(sim.stop)
    if args.duration:
        threading.Timer(args.duration, sim.stop).start()
    try:
        sim.run()
    finally:
        session.close()  # type: ignore[no-untyped-call]
    return 0
