"""``skyring`` console script: one sub-command per module, registered in :data:`COMMANDS`.

Every sub-command module exposes ``add_parser(subparsers)`` and ``run(args) -> int``.
Usage errors and invalid input exit with status 2 and one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from skyring import __version__

COMMANDS: dict[str, str] = {
    "sim": "skyring.sim_cli",
    "agent": "skyring.agent_cli",
    "target": "skyring.target_cli",
    "swarm": "skyring.swarm_cli",
    "db": "skyring.db_cli",
    "serve": "skyring.serve_cli",
    "demo": "skyring.demo_cli",
    "router": "skyring.router_cli",
    "bus-credentials": "skyring.bus_cli",
}
"""Sub-command name -> module implementing it (imported lazily)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"skyring: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="skyring", description="Cooperative multi-UAV standoff tracking")
    parser.add_argument("--version", action="version", version=f"skyring {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module in COMMANDS.items():
        importlib.import_module(module).add_parser(sub, name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rc: int = importlib.import_module(COMMANDS[args.command]).run(args)
    except KeyboardInterrupt:
        sys.stderr.write("skyring: interrupted\n")
        return 130
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
