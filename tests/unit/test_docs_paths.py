"""Every module, name and file the docs point at exists (README.md, docs/*.md), so a move or a
rename that forgets the docs fails here instead of leaving them stale.

Checked: dotted names of the project's packages (``server.api.errors``,
``protocol.control.control_params``: the longest importable module, then attributes; a logger
name of the source, e.g. ``skyring.protocol``, counts too) and paths under the repository's own
folders (``server/ingest/worker.py``, ``protocol/presets/``; a ``*`` is a glob that must match).
"""

from __future__ import annotations

import importlib
import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
PACKAGES = ("server", "sim_core", "protocol", "skyring", "uav_agent")
FOLDERS = (*PACKAGES, "tests", "bench", "deploy", "web", "docs")

# not after a word character, "/" or ".": "var/skyring.db" is a file, not the module "skyring.db"
DOTTED = re.compile(rf"(?<![\w/.-])(?:{'|'.join(PACKAGES)})(?:\.[A-Za-z_]\w*)+")
PATH = re.compile(rf"(?<![\w/.-])(?:{'|'.join(FOLDERS)})/[\w./*-]*")
WIRE_NAMES = frozenset({"skyring.v1"})
"""Dotted names on the wire that are not modules: the WebSocket subprotocol (docs/api.md)."""
LOGGER = re.compile(r"""getLogger\(\s*["']([\w.]+)["']|LOGGER_NAME[^=\n]*=\s*["']([\w.]+)["']""")


def _mentions(pattern: re.Pattern[str]) -> list[tuple[str, int, str]]:
    found = []
    for doc in DOCS:
        for n, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
            found += [(doc.name, n, m.group(0).rstrip(".")) for m in pattern.finditer(line)]
    return found


@cache
def _loggers() -> frozenset[str]:
    names: set[str] = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            names.update(a or b for a, b in LOGGER.findall(path.read_text(encoding="utf-8")))
    return frozenset(names)


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def _exists(path: str) -> bool:
    return any(ROOT.glob(path.rstrip("/"))) if "*" in path else (ROOT / path).exists()


def test_the_docs_are_found_and_name_things() -> None:
    assert {d.name for d in DOCS} >= {"README.md", "architecture.md", "agents.md", "operations.md", "wire.md"}
    assert len(_mentions(DOTTED)) > 20 and len(_mentions(PATH)) > 50
    assert "skyring.protocol" in _loggers()


def test_every_dotted_name_in_the_docs_exists() -> None:
    stale = [f"{doc}:{n}: {name}" for doc, n, name in _mentions(DOTTED)
             if name not in _loggers() | WIRE_NAMES and not _resolves(name)]  # fmt: skip
    assert stale == []


def test_every_repository_path_in_the_docs_exists() -> None:
    stale = [f"{doc}:{n}: {path}" for doc, n, path in _mentions(PATH) if not _exists(path)]
    assert stale == []


@pytest.mark.parametrize(
    ("name", "ok"),
    [("server.api.errors", True), ("protocol.control.control_params", True), ("server.api.nope", False),
     ("server.store.repo.TELEMETRY_COLUMNS", True), ("sim_core.feasibility", False)],
)  # fmt: skip
def test_a_name_resolves_only_if_it_exists(name: str, ok: bool) -> None:
    assert _resolves(name) is ok


def test_the_patterns_skip_files_and_foreign_paths() -> None:
    line = "`var/skyring.db`, `/etc/skyring/tls`, `server/ingest/worker.py`, `server.station`."
    assert [m.group(0).rstrip(".") for m in DOTTED.finditer(line)] == ["server.station"]
    assert [m.group(0) for m in PATH.finditer(line)] == ["server/ingest/worker.py"]
    assert _exists("protocol/presets/*.json") and not _exists("server/nope/*.py")
