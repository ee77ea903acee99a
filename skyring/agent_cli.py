"""``skyring agent``: one agent host running K simulated UAVs (issue: UAV agents over Zenoh).

``skyring agent --id uav-1 --id uav-2 …`` | ``--count N --id-prefix P`` | ``--from-spec SPEC.json``
(vehicles placed at the spec's initial states, parked there until their first mission starts;
``--id`` then selects a subset). Runs as a Zenoh peer connected to the router (default
``tcp/127.0.0.1:7447``) until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from protocol import DEFAULT_ROUTER_ENDPOINT, Keys, add_zenoh_arguments, validate_id
from protocol.errors import one_line, path_or_root
from protocol.mission import MissionSpec
from protocol.zenoh_config import build_config, bus_credentials_from_args
from skyring.runtime import fail, on_shutdown, positive_float, vec2


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="run an agent host with K simulated UAVs")
    p.add_argument("--id", dest="ids", action="append", default=[], help="a UAV id (repeatable)")
    p.add_argument("--count", type=int, help="number of UAVs named ID_PREFIX-1..N")
    p.add_argument("--id-prefix", default="uav", help="prefix for --count (default uav)")
    p.add_argument("--from-spec", type=Path, help="place the spec's UAVs at its initial states")
    p.add_argument("--position", type=vec2, default=(1000.0, 0.0), help="X,Y of the first UAV without a spec (m)")
    p.add_argument("--host-id", help="id of this host (default: from the first UAV id)")
    p.add_argument("--prefix", default="skyring", help="key prefix (default skyring)")
    p.add_argument("--control-hz", type=positive_float, default=20.0, help="controller rate, mission time")
    p.add_argument("--publish-hz", type=positive_float, default=10.0, help="state publish rate, mission time")
    p.add_argument("--stale-s", type=positive_float, default=1.0, help="neighbour staleness limit, wall s")
    p.add_argument("--time-scale", type=positive_float, default=1.0, help="clock before any mission")
    p.add_argument("--duration", type=positive_float, help="stop after this many wall seconds")
    p.add_argument("-v", "--verbose", action="store_true")
    add_zenoh_arguments(p)


def build_vehicles(args: argparse.Namespace) -> list[Any]:
    """Vehicles from the flags (ValueError with the reason on bad input)."""
    from uav_agent.vehicle import Vehicle

    if args.from_spec is not None:
        spec = MissionSpec.model_validate_json(args.from_spec.read_bytes())
        chosen = [u for u in spec.uavs if not args.ids or u.id in args.ids]
        missing = set(args.ids) - {u.id for u in spec.uavs}
        if missing:
            raise ValueError(f"--id {sorted(missing)} not in {args.from_spec}")
        return [
            Vehicle(
                u.id,
                u.position_m[0],
                u.position_m[1],
                u.heading_rad,
                altitude_m=u.altitude_m,
                parked=True,
                cruise_mps=spec.nominal_airspeed_mps,
                turn_rate_max_radps=spec.turn_rate_max_radps,
                wind_mps=spec.wind_mps,
            )
            for u in chosen
        ]
    ids = list(args.ids)
    if args.count is not None:
        if not 1 <= args.count <= 100_000:
            raise ValueError(f"--count must be in 1..100000, got {args.count}")
        ids += [f"{args.id_prefix}-{i + 1}" for i in range(args.count)]
    if not ids:
        raise ValueError("give --id, --count or --from-spec")
    for uid in ids:
        validate_id(uid, what="uav id")
    if len(set(ids)) != len(ids):
        raise ValueError("duplicate UAV ids")
    x0, y0 = args.position
    return [Vehicle(uid, x0, y0 + 150.0 * i, 0.0, altitude_m=120.0 + 10.0 * (i % 10)) for i, uid in enumerate(ids)]


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        vehicles = build_vehicles(args)
        keys = Keys(args.prefix)
        from uav_agent.engine import EngineConfig

        cfg = EngineConfig(
            control_dt_s=1.0 / args.control_hz, publish_dt_s=1.0 / args.publish_hz, stale_wall_s=args.stale_s
        )
        host_id = validate_id(args.host_id or f"host-{vehicles[0].uav_id}", what="host id")
        conf = build_config(
            mode=args.mode or "peer",
            connect=args.connect or ([] if args.zenoh_config else [DEFAULT_ROUTER_ENDPOINT]),
            listen=args.listen,
            config_file=args.zenoh_config,
            credentials=bus_credentials_from_args(args, who="agent"),
        )
    except ValidationError as e:
        return fail("agent", f"{args.from_spec}: {one_line(e, label=path_or_root)}")
    except (OSError, ValueError) as e:
        return fail("agent", str(e))
    import zenoh

    from uav_agent.host import AgentHost

    now = time.time_ns()
    for v in vehicles:
        v.t0_ns, v.time_scale = now, args.time_scale
    session = zenoh.open(conf)
    host = AgentHost(session, vehicles, keys=keys, cfg=cfg, host_id=host_id)
    on_shutdown(host.stop)
    try:
        host.declare()
        host.run(max_wall_s=args.duration)
    finally:
        snap = host.snapshot()
        host.close()
        session.close()  # type: ignore[no-untyped-call]
    sys.stderr.write(
        json.dumps(
            {
                "host": host_id,
                "ticks": snap["ticks"],
                "missed_ticks": snap["missed_ticks"],
                "published": snap["published"],
                "malformed": snap["malformed"]["total"],
            }
        )
        + "\n"
    )
    return 0
