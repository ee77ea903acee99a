"""``skyring serve``: the ground station (REST + WebSocket API, Zenoh router, store) until SIGINT/SIGTERM.

Settings come from ``SKYRING_*`` environment variables and an env file (``--env-file``, default
``./.env`` when there is one; the environment wins over the file); the flags here
override them. Invalid settings exit with status 2 and one line naming the variable. The Zenoh
bus is authenticated unless ``SKYRING_ZENOH_AUTH=false`` (docs/operations.md, bus security).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from skyring.runtime import fail

if TYPE_CHECKING:  # the station's modules are imported only once the worker is spawned (server.early)
    from server.early import EarlyStart
    from server.settings import Settings


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="run the ground station (API on --host:--port, embedded Zenoh router)")
    p.add_argument("--host", help="HTTP bind address (SKYRING_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, help="HTTP port (SKYRING_PORT, default 8000)")
    p.add_argument("--database-url", help="sqlite:///PATH or postgresql+psycopg://... (SKYRING_DATABASE_URL)")
    p.add_argument("--zenoh-listen", action="append", help="embedded router endpoint (repeatable)")
    p.add_argument("--zenoh-connect", action="append", help="join this router instead of embedding one")
    p.add_argument("--zenoh-credentials", type=Path, help="bus credentials file (SKYRING_ZENOH_CREDENTIALS_FILE)")
    p.add_argument("--zenoh-acl", type=Path, help="the fleet's ACL file (SKYRING_ZENOH_ACL_FILE)")
    p.add_argument(
        "--zenoh-storage-credentials", type=Path, help="storage worker's file (SKYRING_ZENOH_STORAGE_CREDENTIALS_FILE)"
    )
    p.add_argument("--env-file", type=Path, help="read SKYRING_* settings from this file (default ./.env if present)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The settings given as flags (None = not given)."""
    out: dict[str, Any] = {}
    for flag, key in (
        ("host", "host"),
        ("port", "port"),
        ("database_url", "database_url"),
        ("zenoh_listen", "zenoh_listen"),
        ("zenoh_connect", "zenoh_connect"),
        ("zenoh_credentials", "zenoh_credentials_file"),
        ("zenoh_acl", "zenoh_acl_file"),
        ("zenoh_storage_credentials", "zenoh_storage_credentials_file"),
    ):
        value = getattr(args, flag)
        if value is not None:
            out[key] = value
    return out


def _ports_in_use(settings: Any) -> str | None:
    """Why the server could not listen (a port already taken), or None: checked before starting."""
    import socket

    from protocol.zenoh_config import endpoint_address

    wanted = [("HTTP", settings.host, settings.port)]
    if settings.embedded_router:
        for ep in settings.zenoh_listen:
            address = endpoint_address(ep)
            if address is not None and address[0] == "tcp" and address[2] != 0:
                wanted.append((f"Zenoh router ({ep})", address[1], address[2]))
    for what, host, port in wanted:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind((host, port))
            except OSError as e:
                return f"{what}: cannot listen on {host}:{port}: {e.strerror or e} (is another skyring running?)"
    return None


def run(args: argparse.Namespace) -> int:
    from server.settings import SettingsError, load_settings

    if args.env_file is not None and not args.env_file.is_file():
        return fail("serve", f"--env-file {args.env_file}: no such file")
    try:
        settings = load_settings(args.env_file, **overrides(args))
    except SettingsError as e:
        return fail("serve", str(e))
    busy = settings.bus_credentials_problem or _ports_in_use(settings)
    if busy:
        return fail("serve", busy)
    logging.basicConfig(
        level=args.log_level.upper(), stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    from server.early import start_early

    try:  # the storage worker first, held: it imports while this process does (issue 16 target 6)
        early = start_early(settings)
    except ValueError as e:
        return fail("serve", str(e))
    try:
        return _serve(args, settings, early)
    finally:
        early.close()  # a no-op once the station took them over


def _serve(args: argparse.Namespace, settings: Settings, early: EarlyStart) -> int:
    import uvicorn

    from server.app import create_app

    app = create_app(settings, early=early)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=args.log_level,
        lifespan="on",
        ws_max_size=settings.ws_max_message_bytes,
        ws_per_message_deflate=settings.ws_compression,
        timeout_graceful_shutdown=3,
    )
    server = uvicorn.Server(config)
    try:
        server.run()
    except OSError as e:
        return fail("serve", str(e))
    return 0 if server.started else 1
