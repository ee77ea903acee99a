"""DESIGN §2 package rules, read from the source (every module's AST, lazy imports included).

``sim_core`` imports numpy and its own modules only (no pydantic, no protocol, no I/O
libraries); ``protocol`` imports no project package (zenoh, msgspec and pydantic are fine).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROJECT = ("sim_core", "protocol", "uav_agent", "server", "skyring", "bench", "tests")
STDLIB = frozenset(sys.stdlib_module_names)


def imported_roots(package: str) -> dict[str, set[str]]:
    """Top-level names each module of ``package`` imports (absolute imports; relative ones are its own)."""
    out: dict[str, set[str]] = {}
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no modules under {package}/"
    for path in files:
        roots: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                roots.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                roots.add(package if node.level else (node.module or "").split(".")[0])
        out[str(path.relative_to(ROOT))] = roots
    return out


def test_sim_core_imports_numpy_and_itself_only() -> None:
    # DESIGN §2: numpy, and a compiled kernel where it pays — numba, in sim_core/kernel.py only
    roots = imported_roots("sim_core")
    assert "numba" in roots["sim_core/kernel.py"]
    bad = {
        m: sorted(
            r - STDLIB - {"__future__", "numpy", "sim_core"} - ({"numba"} if m == "sim_core/kernel.py" else set())
        )
        for m, r in roots.items()
    }
    assert {m: r for m, r in bad.items() if r} == {}


def test_protocol_imports_no_project_package() -> None:
    bad = {m: sorted(r & (set(PROJECT) - {"protocol"})) for m, r in imported_roots("protocol").items()}
    assert {m: r for m, r in bad.items() if r} == {}


def test_the_walk_sees_lazy_imports(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "m.py").write_text("def f():\n    from protocol.mission import MissionSpec\n    import pydantic\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert imported_roots("pkg") == {"pkg/m.py": {"protocol", "pydantic"}}
