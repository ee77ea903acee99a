"""``server.store.repo`` is the one place to look for queries: it re-exports every public
function of the per-resource modules, and nothing else (DESIGN §6)."""

from types import ModuleType

import pytest

from protocol.clock import check_time_scale
from protocol.messages import check_json_finite
from server.store import api_tokens, events, missions, repo, sql, telemetry, uavs

RESOURCE_MODULES = (missions, uavs, events, api_tokens, telemetry)


@pytest.mark.parametrize("module", RESOURCE_MODULES, ids=lambda m: m.__name__)
def test_repo_reexports_each_resource_module(module: ModuleType) -> None:
    for name in module.__all__:
        assert getattr(repo, name) is getattr(module, name), name
        assert name in repo.__all__


def test_repo_exports_exactly_the_resources_and_the_shared_names() -> None:
    expected = {n for m in RESOURCE_MODULES for n in m.__all__} | {"Executor", "MAX_PAGE"}
    assert set(repo.__all__) == expected
    assert repo.Executor is sql.Executor and repo.MAX_PAGE == sql.MAX_PAGE == 10_000


def test_shared_checks_name_the_argument() -> None:
    with pytest.raises(ValueError, match=r"limit must be in 1\.\.10000, got 0"):
        sql.check_page(0, 0)
    with pytest.raises(ValueError, match="offset must be >= 0"):
        sql.check_page(1, -1)
    with pytest.raises(ValueError, match=r"detail\.a\[1\] is nan"):
        check_json_finite({"a": [1.0, float("nan")]}, "detail")  # the one home, used by the store
    with pytest.raises(ValueError, match=r"t0_ns must be in 0\.\.2\^63-1"):
        sql.check_stamp_ns(-1, "t0_ns")
    with pytest.raises(ValueError, match=r"time_scale must be in \(0, 1000\]"):
        check_time_scale(0.0)  # the one home, used by the store
