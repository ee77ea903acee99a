"""The one Zenoh configuration helper every Skyring process uses (DESIGN §4, docs/wire.md).

Command line (:func:`add_zenoh_arguments`)::

    --mode {peer,client,router}   session mode (default: the config file's, else peer)
    --connect ENDPOINT            endpoint to connect to, repeatable (tcp/127.0.0.1:7447)
    --listen ENDPOINT             endpoint to listen on, repeatable (tcp/127.0.0.1:0)
    --zenoh-config FILE           Zenoh JSON5 config file: TLS, access control, zenohd, ...
    --credentials FILE            bus credentials (protocol.bus_auth; default $SKYRING_ZENOH_CREDENTIALS_FILE)
    --insecure-bus                no authentication (also SKYRING_ZENOH_AUTH=false); logs a warning

Precedence: the config file is the base; ``--mode``, ``--connect`` and ``--listen`` replace
the file's values when given. Without a file, a peer listens on ``tcp/127.0.0.1:0`` and a
router on ``tcp/127.0.0.1:7447`` (loopback only; Zenoh's own default is every interface).
Multicast scouting is off unless asked for (argument) or enabled by the config file. A router
closes a link whose transmit queue stays full for :data:`ROUTER_WAIT_BEFORE_CLOSE_US` (0.5 s)
instead of Zenoh's 5 s (:func:`build_config`, docs/wire.md §5). A router that scouts nothing
(multicast off, no ``connect``) opens without Zenoh's 0.5 s scouting wait
(:data:`LONE_ROUTER_SCOUTING_DELAY_MS`).

The bus is authenticated by default (docs/operations.md, "Bus security"): ``credentials`` (a
file of :mod:`protocol.bus_auth`, 0600) adds the user, password, ZID and, for a listener, the
dictionary and the access-control list. :func:`bus_credentials_from_args` picks that file or
the explicit opt-out; a session without either is refused with one line.

Zenoh 1.x API used: ``zenoh.Config()`` / ``zenoh.Config.from_file(path)`` then
``Config.insert_json5(key, json5_text)`` with keys ``mode``, ``connect/endpoints``,
``listen/endpoints``, ``scouting/multicast/enabled``, ``scouting/delay`` (ms),
``transport/link/tx/queue/congestion_control/block/wait_before_close`` (µs); ``zenoh.open(config)``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Final, Literal, TypeAlias, get_args

import zenoh

__all__ = [
    "AUTH_ENV",
    "COMMAND_PRIORITY",
    "CREDENTIALS_ENV",
    "DEFAULT_ROUTER_ENDPOINT",
    "DEFAULT_ROUTER_PORT",
    "LONE_ROUTER_SCOUTING_DELAY_MS",
    "LOOPBACK_PEER_LISTEN",
    "MODES",
    "ROUTER_WAIT_BEFORE_CLOSE_US",
    "SCOUTING_DELAY_KEY",
    "TARGET_STATE_PRIORITY",
    "WAIT_BEFORE_CLOSE_KEY",
    "Mode",
    "add_zenoh_arguments",
    "auth_opted_out",
    "build_config",
    "bus_credentials_from_args",
    "config_from_args",
    "endpoint_address",
    "free_loopback_port",
    "has_match",
    "insecure_warning",
    "open_router",
    "validate_endpoint",
]

Mode: TypeAlias = Literal["peer", "client", "router"]
MODES: Final[tuple[str, ...]] = get_args(Mode)
DEFAULT_ROUTER_PORT: Final = 7447
DEFAULT_ROUTER_ENDPOINT: Final = f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"
"""Where the ground station's router listens by default and agents connect (DESIGN §4)."""
LOOPBACK_PEER_LISTEN: Final = "tcp/127.0.0.1:0"
"""A peer's default listen endpoint: loopback, port chosen by the OS, learned by gossip."""

_ZENOH_DEFAULTS: Final = zenoh.Config()
"""Zenoh's own defaults, to tell a value a config file set from one it left alone."""
_HOST_PORT_PROTOCOLS: Final = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_PATH_PROTOCOLS: Final = frozenset({"unixsock-stream"})


AUTH_ENV: Final = "SKYRING_ZENOH_AUTH"
"""Set to ``false`` (or 0, no, off) to run the bus unauthenticated (a warning is logged)."""
CREDENTIALS_ENV: Final = "SKYRING_ZENOH_CREDENTIALS_FILE"
"""A credentials file for sessions given no ``--credentials`` (holds a path, never a secret)."""

RECONNECT_RETRY: Final = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""Reconnect policy of sessions that connect to a router (unless their config file sets one)."""

WAIT_BEFORE_CLOSE_KEY: Final = "transport/link/tx/queue/congestion_control/block/wait_before_close"
"""Zenoh 1.10's longest wait (µs) for room in a link's transmit queue when pushing a BLOCK message;
when it runs out the link's transport is closed (Zenoh's default 5 000 000)."""
SCOUTING_DELAY_KEY: Final = "scouting/delay"
"""How long (ms) ``zenoh.open`` of a peer or a router waits for what scouting finds before it returns
(Zenoh 1.10: 500 ms, also with multicast scouting off)."""
LONE_ROUTER_SCOUTING_DELAY_MS: Final = 0
"""The :data:`SCOUTING_DELAY_KEY` of a router that scouts nothing (multicast off, no ``connect``
endpoints; unless its config file sets one): its listeners are up when ``open`` returns, so the
wait was 0.5 s of every ground station's and ``skyring router``'s start for nothing."""
ROUTER_WAIT_BEFORE_CLOSE_US: Final = 500_000
"""A Skyring router's :data:`WAIT_BEFORE_CLOSE_KEY` (µs): 0.5 s, not Zenoh's 5 s (docs/wire.md §5).

A Zenoh 1.10 router pushes each message toward its consumers from the receiving link's task; a BLOCK
message toward a consumer whose transmit queue is full (a partitioned or frozen host) waits up to
this long, holding that queue's lock, and only then is the consumer's link closed, asynchronously.
Every sender with a BLOCK message of the same priority already on its way to that consumer waits
behind the lock and then up to this long again (read in Zenoh's pipeline and measured: the target's
state timed out, then a host's UAV state queued behind it; eclipse-zenoh/zenoh#1876). A sender is
stalled up to ``period + k * wait``, k such senders: with k = 2 another host's states stopped up to
1.08 s at 10 Hz, over the 1 s stale threshold; the target's own priority
(:data:`TARGET_STATE_PRIORITY`) takes it out of the UAV states' queue (k = 1: up to 0.6 s). A shorter
wait costs the station: with 0.3 s the embedded router closed the storage worker's link at 40 k
states/s (3 of 3 runs logged; 61-107 k states lost in 4 of 5), with 0.5 s never (5 runs; docs/capacity.md,
"Router wait"). Only a consumer whose queue
stays full 0.5 s (it reads nothing while its socket buffers and the router's queue, two 64 kB batches
per priority, are full) is cut off; its session re-opens once it reads again."""
TARGET_STATE_PRIORITY: Final = zenoh.Priority.DATA_HIGH
"""The priority of target states (``uav_agent.target``); UAV states keep Zenoh's default ``DATA``.

A router queues each priority toward a consumer apart, behind a lock of its own: a target state that
waits for room toward a cut-off host no longer holds up the other hosts' UAV states to it, nor they
it (:data:`ROUTER_WAIT_BEFORE_CLOSE_US`). Ahead of UAV states on a busy link: one 10 Hz stream."""
COMMAND_PRIORITY: Final = zenoh.Priority.INTERACTIVE_HIGH
"""The priority of the station's command queries (:func:`protocol.command_client.zenoh_attempt`): a
queue of its own toward each agent host. Toward a host that stops reading, the state queues fill (its
states go DROP, docs/wire.md §5) and a BLOCK query behind them would make the router wait and close
the host's link after all; in a queue with nothing else, the query waits for the host. Measured
2026-12-18 (a host SIGSTOPped 6 s, 20 queries sent meanwhile, twice each): at ``DATA`` its link was
closed and its token withdrawn in both runs, at a priority of their own never."""


def validate_endpoint(endpoint: str, *, listen: bool = False) -> str:
    """Return ``endpoint`` if it has the shape ``proto/host:port[?metadata][#config]``.

    ``proto`` is one of tcp, udp, tls, quic, ws (host ``name``, ``a.b.c.d`` or ``[v6]``,
    port 1..65535, or 0 for a listen endpoint: the OS picks) or ``unixsock-stream/PATH``.
    Raises ValueError naming what is wrong.
    """
    if not isinstance(endpoint, str) or not endpoint:
        raise ValueError(f"endpoint must be a non-empty string, got {endpoint!r}")
    if any(c.isspace() for c in endpoint):
        raise ValueError(f"endpoint {endpoint!r} must not contain whitespace")
    proto, sep, rest = endpoint.partition("/")
    if not sep or not proto:
        raise ValueError(f"endpoint {endpoint!r} must look like proto/host:port, e.g. {DEFAULT_ROUTER_ENDPOINT}")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if proto in _PATH_PROTOCOLS:
        if not address:
            raise ValueError(f"endpoint {endpoint!r} needs a socket path after {proto}/")
        return endpoint
    if proto not in _HOST_PORT_PROTOCOLS:
        known = ", ".join(sorted(_HOST_PORT_PROTOCOLS | _PATH_PROTOCOLS))
        raise ValueError(f"endpoint {endpoint!r}: unsupported protocol {proto!r} (one of {known})")
    host, colon, port_text = address.rpartition(":")
    if not colon or not host:
        raise ValueError(f"endpoint {endpoint!r} must be {proto}/host:port")
    if host.startswith("[") != host.endswith("]") or (host.startswith("[") and len(host) < 3):
        raise ValueError(f"endpoint {endpoint!r}: IPv6 host must be written [addr]")
    if not host.startswith("[") and ":" in host:
        raise ValueError(f"endpoint {endpoint!r}: IPv6 host must be written [addr]")
    if not port_text.isdigit():
        raise ValueError(f"endpoint {endpoint!r}: port {port_text!r} is not a number")
    port = int(port_text)
    low = 0 if listen else 1
    if not low <= port <= 65535:
        raise ValueError(f"endpoint {endpoint!r}: port {port} outside {low}..65535")
    return endpoint


def endpoint_address(endpoint: str) -> tuple[str, str, int] | None:
    """``(proto, host, port)`` of a valid ``proto/host:port`` endpoint (an IPv6 host without its
    brackets), or None for a socket path. Raises ValueError as :func:`validate_endpoint`."""
    validate_endpoint(endpoint, listen=True)
    proto, _, rest = endpoint.partition("/")
    if proto in _PATH_PROTOCOLS:
        return None
    host, _, port = rest.split("#", 1)[0].split("?", 1)[0].rpartition(":")
    return proto, host.removeprefix("[").removesuffix("]"), int(port)


def _validate_endpoints(endpoints: Sequence[str], *, listen: bool) -> list[str]:
    if isinstance(endpoints, str):
        raise ValueError(f"endpoints must be a list of strings, got the string {endpoints!r}")
    return [validate_endpoint(e, listen=listen) for e in endpoints]


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--mode``, ``--connect``, ``--listen`` and ``--zenoh-config`` to ``parser``."""
    group = parser.add_argument_group("zenoh")
    group.add_argument(
        "--mode",
        choices=MODES,
        default=None,
        help="Zenoh session mode (default: the config file's, else peer)",
    )
    group.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=[],
        type=_argparse_endpoint(listen=False),
        help=f"endpoint to connect to, repeatable (e.g. {DEFAULT_ROUTER_ENDPOINT})",
    )
    group.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=[],
        type=_argparse_endpoint(listen=True),
        help=f"endpoint to listen on, repeatable (peer default {LOOPBACK_PEER_LISTEN})",
    )
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        type=Path,
        default=None,
        help="Zenoh JSON5 config file (TLS, access control, an external zenohd); flags override it",
    )
    group.add_argument(
        "--credentials",
        metavar="FILE",
        type=Path,
        default=None,
        help=f"bus credentials file, mode 0600 (default ${CREDENTIALS_ENV}; docs/operations.md)",
    )
    group.add_argument(
        "--insecure-bus",
        action="store_true",
        help=f"no bus authentication (also {AUTH_ENV}=false): anyone reaching the bus may spoof states",
    )


def insecure_warning(who: str) -> str:
    """The one-line warning of a process running the bus unauthenticated."""
    return (
        f"skyring {who}: warning: the Zenoh bus is unauthenticated: anyone who reaches it can publish "
        "UAV states and command the agents (docs/operations.md, bus security)"
    )


def auth_opted_out(environ: Mapping[str, str] | None = None) -> bool:
    """Whether ``SKYRING_ZENOH_AUTH`` says false / 0 / no / off (case-insensitive)."""
    value = (os.environ if environ is None else environ).get(AUTH_ENV, "")
    return value.strip().lower() in {"false", "0", "no", "off"}


def bus_credentials_from_args(args: argparse.Namespace, *, who: str, warn: bool = True) -> Path | None:
    """The credentials file for a session: ``--credentials``, else ``$SKYRING_ZENOH_CREDENTIALS_FILE``.

    None when a Zenoh config file is given instead (``--zenoh-config`` / ``--config``: it sets
    its own security, mutual TLS for instance) or after an explicit opt-out (``--insecure-bus``
    or ``SKYRING_ZENOH_AUTH=false``), which writes :func:`insecure_warning` on stderr unless
    ``warn`` is False. Raises ValueError without any of these."""
    if args.credentials is not None:
        return Path(args.credentials)
    if getattr(args, "zenoh_config", None) is not None or getattr(args, "config", None) is not None:
        return None
    if getattr(args, "insecure_bus", False) or auth_opted_out():
        if warn:
            sys.stderr.write(insecure_warning(who) + "\n")
        return None
    from_env = os.environ.get(CREDENTIALS_ENV)
    if from_env:
        return Path(from_env)
    raise ValueError(
        f"no bus credentials: give --credentials FILE or set {CREDENTIALS_ENV} (docs/operations.md, "
        f"bus security), or opt out with --insecure-bus / {AUTH_ENV}=false"
    )


def _argparse_endpoint(*, listen: bool) -> Callable[[str], str]:
    def parse(text: str) -> str:
        try:
            return validate_endpoint(text, listen=listen)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = "endpoint"  # argparse names the type in its error message
    return parse


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """:func:`build_config` from the options added by :func:`add_zenoh_arguments`."""
    return build_config(
        mode=args.mode,
        connect=args.connect,
        listen=args.listen,
        config_file=args.zenoh_config,
        credentials=getattr(args, "credentials", None),
    )


def build_config(
    *,
    mode: Mode | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    multicast_scouting: bool | None = None,
    credentials: str | Path | None = None,
    acl_file: str | Path | None = None,
    own_zid: bool = True,
) -> zenoh.Config:
    """A validated ``zenoh.Config``.

    ``mode``: None keeps the file's mode (Zenoh default peer). ``connect`` / ``listen``: replace
    the file's endpoints when non-empty; with neither a file nor ``listen``, peers and routers
    listen on loopback (module docstring). ``multicast_scouting``: True or False forces it; None
    (default) means off unless the config file enables it. A router's ``wait_before_close`` is
    :data:`ROUTER_WAIT_BEFORE_CLOSE_US` unless the config file sets a value other than Zenoh's
    default; a router that scouts nothing opens at once (:data:`LONE_ROUTER_SCOUTING_DELAY_MS`).
    ``credentials``: a :mod:`protocol.bus_auth` file (0600) applied last; ``acl_file``
    replaces its access-control list; ``own_zid=False`` leaves the file's ZID out (a second session
    on the same identity, such as the station's storage worker). A client takes only the user and
    password (it accepts no links). Raises ValueError for a bad mode or endpoint, a config file
    that is missing or that Zenoh cannot parse, or a credentials file refused by
    :func:`protocol.bus_auth.load_credentials` (the message names the file).
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {', '.join(MODES)}")
    connect_eps = _validate_endpoints(connect, listen=False)
    listen_eps = _validate_endpoints(listen, listen=True)
    config = _load_file(Path(config_file)) if config_file is not None else zenoh.Config()
    if mode is not None:
        config.insert_json5("mode", json.dumps(mode))
    elif config_file is None:
        config.insert_json5("mode", json.dumps("peer"))
    effective_mode = json.loads(config.get_json("mode")) or "peer"
    if connect_eps:
        config.insert_json5("connect/endpoints", json.dumps(connect_eps))
        if json.loads(config.get_json("connect/retry")) is None:
            # Zenoh's default backs off to 4 s between attempts: after a router restart an agent
            # could stay away for 4 s. Retry at least once a second (docs/wire.md, reconnect).
            config.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    if not listen_eps and config_file is None:
        if effective_mode == "peer":
            listen_eps = [LOOPBACK_PEER_LISTEN]
        elif effective_mode == "router":
            listen_eps = [DEFAULT_ROUTER_ENDPOINT]
    if listen_eps:
        config.insert_json5("listen/endpoints", json.dumps(listen_eps))
    if effective_mode == "router" and config.get_json(WAIT_BEFORE_CLOSE_KEY) == _ZENOH_DEFAULTS.get_json(
        WAIT_BEFORE_CLOSE_KEY
    ):  # the file kept Zenoh's 5 s: a router must not stall every sender on one stuck consumer
        config.insert_json5(WAIT_BEFORE_CLOSE_KEY, json.dumps(ROUTER_WAIT_BEFORE_CLOSE_US))
    if multicast_scouting is None:
        from_file = json.loads(config.get_json("scouting/multicast/enabled"))
        multicast_scouting = bool(from_file) if from_file is not None else False
    config.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if (
        effective_mode == "router" and not multicast_scouting
        and not json.loads(config.get_json("connect/endpoints"))
        and json.loads(config.get_json(SCOUTING_DELAY_KEY)) is None
    ):  # fmt: skip
        # nothing to scout for: Zenoh's open would only sleep (issue 16 target 6, start-up)
        config.insert_json5(SCOUTING_DELAY_KEY, json.dumps(LONE_ROUTER_SCOUTING_DELAY_MS))
    if credentials is not None:
        from protocol.bus_auth import apply_credentials, load_credentials

        creds = load_credentials(credentials, acl_file=acl_file)
        apply_credentials(config, creds, listener=effective_mode != "client", own_zid=own_zid)
    elif acl_file is not None:
        raise ValueError("an ACL file needs a credentials file (the listener's dictionary)")
    return config


def _load_file(path: Path) -> zenoh.Config:
    if not path.is_file():
        raise ValueError(f"Zenoh config file {str(path)!r} does not exist or is not a file")
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as e:
        first_line = str(e).strip().splitlines()[0] if str(e).strip() else "unreadable"
        raise ValueError(f"Zenoh config file {str(path)!r} cannot be used: {first_line}") from None


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and ``skyring swarm``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def open_router(port: int, *, credentials: str | Path | None = None) -> zenoh.Session:
    """Open a router-mode session listening on ``tcp/127.0.0.1:{port}``, scouting off.

    With ``credentials`` it requires authentication and applies the file's ACL. Raises
    ValueError for a port outside 1..65535 or refused credentials, and OSError if Zenoh cannot listen
    (e.g. the port is taken). Close it with ``session.close()`` or a ``with`` block.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ValueError(f"port must be an int in 1..65535, got {port!r}")
    endpoint = f"tcp/127.0.0.1:{port}"
    config = build_config(mode="router", listen=[endpoint], multicast_scouting=False, credentials=credentials)
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        raise OSError(f"cannot open a Zenoh router on {endpoint}: {str(e).strip().splitlines()[0]}") from None


def has_match(entity: zenoh.Publisher | zenoh.Querier) -> bool:
    """Whether a subscriber (for a publisher) or queryable (for a querier) matches it now.

    Use it to wait for the other side before the first put or get. zenoh-python 1.10's
    stubs type ``matching_status`` as ``bool``, but it returns a ``MatchingStatus`` object,
    which is always truthy; the answer is its ``.matching``.
    """
    status: object = entity.matching_status
    return bool(getattr(status, "matching", status))
