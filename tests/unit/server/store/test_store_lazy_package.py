"""``server.store`` imports its modules on first use (PEP 562, server/store/__init__.py), so the
storage worker (server/ingest/worker.py) starts without the repository and alembic: its imports
are most of the time ``skyring serve`` waits before ``/readyz`` (issue 16 target 6,
bench/startup.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import server.store as store

WORKER_IMPORTS = """
import contextlib, json, runpy, sys
sys.argv = ["worker", "--database-url", "sqlite://", "--insecure-bus", "--report-s", "99"]
with contextlib.suppress(SystemExit):  # the worker imports what it needs, then refuses --report-s 99
    runpy.run_module("server.ingest.worker", run_name="__main__")
print(json.dumps(sorted(m for m in sys.modules if m.startswith(("alembic", "server.store", "fastapi")))))
"""
"""The real worker's imports: it runs until its argument check (exit 2), then the modules are listed."""


def test_the_storage_workers_imports_leave_out_the_repository_alembic_and_fastapi() -> None:
    out = subprocess.run(
        [sys.executable, "-c", WORKER_IMPORTS], capture_output=True, text=True, timeout=120, check=True
    )
    loaded = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert {"server.store.writer", "server.store.db", "server.store.telemetry"} <= loaded
    assert not {m for m in loaded if m.startswith(("alembic", "fastapi"))}, loaded
    assert "server.store.repo" not in loaded and "server.store.migrate" not in loaded, loaded


@pytest.mark.parametrize("name", store.__all__)
def test_every_exported_name_resolves_to_the_object_of_its_module(name: str) -> None:
    value = getattr(store, name)
    assert value is not None
    home = store._HOMES[name]
    module = sys.modules[home]
    assert value is (module if home == f"server.store.{name}" else getattr(module, name))


def test_an_unknown_name_is_an_attribute_error_and_a_submodule_still_imports() -> None:
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        store.nope  # noqa: B018
    from server.store import models  # a submodule that is not an exported name

    assert models.Telemetry.__tablename__ == "telemetry"
    assert set(store.__all__) == set(store._HOMES) and sorted(dir(store)) == sorted(store.__all__)
