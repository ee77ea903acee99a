"""The bench scripts (bench/*.py, run as ``python bench/NAME.py``) loaded as modules for their unit tests."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[3] / "bench"


def load_bench(name: str) -> ModuleType:
    """``bench/{name}.py`` as module ``bench_{name}`` (with bench/ on the path while it loads: the
    scripts import their neighbours, calibrate and pipeline, by name)."""
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


@pytest.fixture(scope="module")
def pipeline() -> ModuleType:
    return load_bench("pipeline")


@pytest.fixture(scope="module")
def trust() -> ModuleType:
    return load_bench("trust")


@pytest.fixture(scope="module")
def calibrate() -> ModuleType:
    return load_bench("calibrate")


@pytest.fixture(scope="module")
def control() -> ModuleType:
    return load_bench("control")


@pytest.fixture(scope="module")
def soak() -> ModuleType:
    return load_bench("soak")


@pytest.fixture(scope="module")
def agents() -> ModuleType:
    return load_bench("agents")


@pytest.fixture(scope="module")
def baseline() -> ModuleType:
    return load_bench("baseline")
