"""``skyring bus-credentials``: issue the bus credentials of a deployment (docs/operations.md, bus security).

``skyring bus-credentials DIR [--router USER] [--station USER] [--storage USER]
[--agent USER=UAV,UAV…]… [--target USER=TARGET…]… [--prefix P]`` writes into DIR (created
0700) a random password per identity, the dictionary the listeners check, the ACL
(:func:`protocol.bus_auth.acl_for`) and one ``USER.json`` per identity (all 0600), then prints
the files it wrote (paths only, never a password). Running it again rotates every password:
hand each process its new file and restart the listeners (the router, the agent hosts).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Literal

from protocol import Keys
from protocol.bus_auth import Identity, issue
from skyring.runtime import fail


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="issue bus credentials and the ACL of a deployment into a folder")
    p.add_argument("directory", type=Path, help="folder to write (created 0700; existing files are replaced)")
    p.add_argument("--router", default="router", help="the router's user (default router; '' for none)")
    p.add_argument("--station", default="station", help="the ground station's user (default station; '' for none)")
    p.add_argument("--storage", default="storage", help="the storage worker's user (default storage; '' for none)")
    p.add_argument("--agent", action="append", default=[], metavar="USER=UAV,…", help="an agent host and its UAVs")
    p.add_argument("--target", action="append", default=[], metavar="USER=TARGET,…", help="a target process")
    p.add_argument("--prefix", default="skyring", help="key prefix (default skyring)")
    p.add_argument("--router-zid", help="the router ID its config pins (deploy/zenoh/router-auth.json5)")


def _owned(text: str, flag: str) -> tuple[str, tuple[str, ...]]:
    user, sep, ids = text.partition("=")
    owned = tuple(i for i in ids.split(",") if i)
    if not sep or not user or not owned:
        raise ValueError(f"{flag} {text!r}: write USER=ID[,ID…]")
    return user, owned


def identities(args: argparse.Namespace) -> list[Identity]:
    """The identities the flags name (ValueError with the reason)."""
    out: list[Identity] = []
    fixed: tuple[tuple[str, Literal["router", "station", "storage"]], ...] = (
        (args.router, "router"),
        (args.station, "station"),
        (args.storage, "storage"),
    )
    for user, role in fixed:
        if user:
            out.append(Identity(user, role))
    for text in args.agent:
        user, uavs = _owned(text, "--agent")
        out.append(Identity(user, "agent", uav_ids=uavs, host_id=user))
    for text in args.target:
        user, targets = _owned(text, "--target")
        out.append(Identity(user, "target", target_ids=targets))
    return out


def run(args: argparse.Namespace) -> int:
    try:
        fixed = {args.router: args.router_zid} if args.router_zid and args.router else None
        files = issue(args.directory, identities(args), keys=Keys(args.prefix), fixed_zids=fixed)
    except (OSError, ValueError) as e:
        return fail("bus-credentials", str(e))
    sys.stdout.write(json.dumps({user: str(path) for user, path in files.items()}, indent=1) + "\n")
    return 0
