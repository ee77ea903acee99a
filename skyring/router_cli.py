"""``skyring router``: a router-mode Zenoh process, the bus of a deployment (DESIGN §1, §4).

``skyring router [--listen ENDPOINT]… [--config FILE]`` opens one router session and holds it
until SIGINT or SIGTERM, then closes it and exits 0. It stands in for ``zenohd`` where no such
binary is installed (docker-compose uses the official ``eclipse/zenoh`` image instead): the
ground station joins it in client mode (``SKYRING_ZENOH_CONNECT``), agent hosts as peers
(``--connect``), and the peers keep their direct links should it die.

Built with :func:`protocol.zenoh_config.build_config`: the config file (JSON5, for TLS or access
control) is the base and ``--listen`` replaces its endpoints; without either, it listens on
``tcp/127.0.0.1:7447``. Multicast scouting is off unless the file enables it. ``--credentials
FILE`` (a :mod:`protocol.bus_auth` file holding a dictionary and an ACL) makes it refuse anyone
without a valid user and password and drop what the ACL does not allow; without it (and
without ``--insecure-bus``, ``SKYRING_ZENOH_AUTH=false`` or a ``--config`` that sets its own
security, such as mutual TLS) it refuses to start. A bad endpoint, a
missing or unreadable file, or an endpoint Zenoh cannot listen on exits 2 with one line.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import threading
from pathlib import Path
from typing import Any

from protocol.zenoh_config import (
    DEFAULT_ROUTER_ENDPOINT,
    build_config,
    bus_credentials_from_args,
    endpoint_address,
    insecure_warning,
)
from skyring.runtime import fail, on_shutdown


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="run a Zenoh router (the bus of a deployment) until SIGINT/SIGTERM")
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=[],
        help=f"endpoint to listen on, repeatable (default {DEFAULT_ROUTER_ENDPOINT}, or the config file's)",
    )
    p.add_argument("--config", type=Path, help="Zenoh JSON5 config file (TLS, access control); --listen overrides it")
    p.add_argument(
        "--credentials",
        type=Path,
        help="bus credentials file with the dictionary and ACL, mode 0600 (default $SKYRING_ZENOH_CREDENTIALS_FILE)",
    )
    p.add_argument(
        "--insecure-bus", action="store_true", help="accept anyone (also SKYRING_ZENOH_AUTH=false); logs a warning"
    )


def run(args: argparse.Namespace) -> int:
    try:
        credentials = bus_credentials_from_args(args, who="router", warn=False)  # warned once listening
        config = build_config(mode="router", listen=args.listen, config_file=args.config, credentials=credentials)
        if credentials is not None and json.loads(config.get_json("transport/auth/usrpwd/dictionary_file")) is None:
            raise ValueError(f"credentials file {str(credentials)!r} has no dictionary_file: a router checks others")
    except ValueError as e:
        return fail("router", str(e))
    import zenoh

    from server.settings import is_loopback_host

    listen: list[str] = json.loads(config.get_json("listen/endpoints")) or []
    stop = threading.Event()
    on_shutdown(stop.set)  # before opening: a signal while it opens still ends in a clean close
    try:
        session = zenoh.open(config)
    except zenoh.ZError as e:
        return fail("router", f"cannot open the router on {', '.join(listen)}: {_reason(e)}")
    try:
        sys.stderr.write(f"skyring router: {session.info.zid()} listening on {', '.join(listen)}\n")
        if credentials is None and args.config is None:  # opted out: one warning per exposure
            exposed = [e for e in listen if (a := endpoint_address(e)) is not None and not is_loopback_host(a[1])]
            for endpoint in exposed:
                sys.stderr.write(
                    f"skyring router: warning: {endpoint} is reachable beyond this machine and Zenoh "
                    "authenticates no one without credentials or a config file (docs/operations.md)\n"
                )
            if not exposed:
                sys.stderr.write(insecure_warning("router") + "\n")
        sys.stderr.flush()
        while not stop.wait(0.5):  # a timed wait: the signal handler runs between two of them
            pass
    finally:
        session.close()  # type: ignore[no-untyped-call]
    return 0


def _reason(error: Exception) -> str:
    """Zenoh's message on one line, without the Rust source locations it appends."""
    lines = str(error).strip().splitlines() or ["unknown error"]
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", lines[0]).strip()
