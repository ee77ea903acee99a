"""The public surface of server.store, and the package boundary (server never imports uav_agent)."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import server
import server.store

SERVER_DIR = Path(server.__file__).parent
MODULES = [
    "db",
    "decimate",
    "errors",
    "migrate",
    "models",
    "records",
    "repo",
    "scratch",
    "tokens",
    "types",
    "writer",
]


def test_exported_members() -> None:
    assert sorted(server.store.__all__) == sorted(
        [
            "API_ROLES",
            "MISSION_STATES",
            "AlreadyExists",
            "ApiRole",
            "Base",
            "EventRecord",
            "MissionExists",
            "MissionNotFound",
            "MissionRecord",
            "MissionState",
            "MissionUavRecord",
            "NewToken",
            "NotFound",
            "SeqCoverage",
            "StoreError",
            "TelemetrySample",
            "TelemetryWriter",
            "TokenRecord",
            "UavRecord",
            "UavSeen",
            "VersionConflict",
            "alembic_config",
            "current_revision",
            "head_revision",
            "make_engine",
            "normalize_url",
            "repo",
            "session_factory",
            "upgrade",
            "writes",
        ]
    )
    for name in server.store.__all__:
        assert hasattr(server.store, name), name


def test_every_module_exports_what_it_defines() -> None:
    for name in MODULES:
        module = importlib.import_module(f"server.store.{name}")
        assert module.__doc__, name
        for member in module.__all__:
            assert hasattr(module, member), f"{name}.{member}"


def test_error_hierarchy() -> None:
    from server.store import errors

    assert issubclass(errors.MissionNotFound, errors.NotFound)
    assert issubclass(errors.NotFound, LookupError) and issubclass(errors.NotFound, errors.StoreError)
    assert issubclass(errors.MissionExists, errors.AlreadyExists)
    assert issubclass(errors.VersionConflict, errors.StoreError)
    assert issubclass(errors.LastAdmin, errors.StoreError)


def test_server_never_imports_uav_agent() -> None:
    offenders = []
    for path in SERVER_DIR.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path}: {n}" for n in names if n.split(".")[0] in {"uav_agent", "skyring"}]
    assert offenders == []
