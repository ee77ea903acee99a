"""``skyring db upgrade|current``: apply the store's Alembic migrations (issue "Ground station").

The database is ``--url``, else ``SKYRING_DATABASE_URL`` from the environment or the env file
(``--env-file``, default ``./.env`` when there is one), else ``sqlite:///var/skyring.db``.
Exit status 2 with one line for a bad URL or an unreachable database.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from skyring.runtime import fail


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="database migrations of the ground-station store")
    p.add_argument("action", choices=["upgrade", "current"], help="upgrade to head, or show the revision")
    p.add_argument("--url", help="database URL (default: SKYRING_DATABASE_URL or sqlite:///var/skyring.db)")
    p.add_argument("--env-file", type=Path, help="read SKYRING_* settings from this file (default ./.env if present)")


def run(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import SQLAlchemyError

    from server.settings import SettingsError, load_settings
    from server.store.migrate import current_revision, head_revision, upgrade

    if args.env_file is not None and not args.env_file.is_file():
        return fail("db", f"--env-file {args.env_file}: no such file")
    try:
        url = args.url or load_settings(args.env_file).database_url
        if args.action == "upgrade":
            upgrade(url)
        rev = current_revision(url)
    except (SettingsError, ValueError) as e:
        return fail("db", str(e))
    except SQLAlchemyError as e:
        return fail("db", f"database error: {str(e).splitlines()[0]}")
    sys.stdout.write(
        json.dumps({"revision": rev, "head": head_revision(), "up_to_date": rev == head_revision()}) + "\n"
    )
    return 0
