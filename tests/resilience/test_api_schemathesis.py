"""Property-based conformance of the whole API to its OpenAPI document (issue 13 §6, issue 15).

A real ``skyring serve`` on loopback (what users run: uvicorn, its own store, the embedded Zenoh
router), its ``/openapi.json`` loaded with schemathesis, and for each caller — an admin token, a
viewer token, no token — at least :data:`CASES_PER_ROLE` generated requests over every operation:

* schemathesis' coverage cases of every operation (each field at its bounds, of the wrong type,
  missing; positive and negative), then
* :data:`FUZZED_PER_MODE` fuzzed cases that fit the schema (positive) and as many that break it
  (negative), half of each on the routes of a mission that exists (a draft made for the run,
  DELETE left out), so that bodies and parameters are judged rather than answered 404.

Every response must be a non-5xx whose status, content type, headers and body are the ones the
document declares for that operation, and every negative request must be refused with a 4xx.
Failures are collected, not shrunk, so one run reports them all within its time bound; the
figures (cases, seconds, statuses) are printed as one ``RESILIENCE {json}`` line.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.integration.system.conftest import ADMIN_TOKEN, System

pytestmark = pytest.mark.timeout(300)

CASES_PER_ROLE = 1000
"""Generated requests per caller, at least (coverage and fuzzed)."""
FUZZED_PER_MODE = 300
"""Fuzzed cases per generation mode and caller (after the coverage cases)."""
TIME_BOUND_S = 120.0
"""Wall time one caller's cases may take on a loaded CI machine."""
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[System, dict[str, str]]]:
    system = System(Path(tmp_path_factory.mktemp("schemathesis")))
    system.serve(extra_env={"SKYRING_COMMAND_TIMEOUT_S": "0.3", "SKYRING_COMMAND_ATTEMPTS": "1"})
    try:
        viewer = system.api("POST", "/api/v1/tokens", {"name": "fuzz viewer", "role": "viewer"})["token"]
        yield system, {"admin": ADMIN_TOKEN, "viewer": viewer}
    finally:
        system.stop("server")
    assert "unhandled error" not in system.log("server"), system.log("server")[-4000:]


def _run(
    schema: Any, mode: GenerationMode, n: int, call: Callable[[Any], None], path_parameters: dict[str, str] | None
) -> None:
    @settings(
        max_examples=n,
        deadline=None,
        database=None,
        derandomize=True,  # the same cases every run
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(case=schema.as_strategy(generation_mode=mode, path_parameters=path_parameters))
    def generated(case: Any) -> None:
        call(case)

    generated()


@pytest.mark.parametrize("role", ["admin", "viewer", None])
def test_every_generated_request_gets_a_conforming_answer(
    served: tuple[System, dict[str, str]], role: str | None, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    system, tokens = served
    schema = schemathesis.openapi.from_url(f"{system.base}/openapi.json")
    schema.config.generation.update(with_security_parameters=False)  # the caller's credential is ours to set
    counts: Counter[str] = Counter()
    statuses: Counter[int] = Counter()
    failures: list[str] = []

    def call(phase: str) -> Callable[[Any], None]:
        def one(case: Any) -> None:
            if role is not None:
                case.headers = {**(case.headers or {}), "Authorization": f"Bearer {tokens[role]}"}
            counts[phase] += 1
            try:
                response = case.call(base_url=system.base, timeout=30)
                statuses[response.status_code] += 1
                case.validate_response(response, checks=[*CHECKS, negative_data_rejection])  # the last: negative only
            except (Exception, BaseExceptionGroup) as e:  # a failed check (a FailureGroup): kept, the run goes on
                if len(failures) < 20:
                    failures.append(f"{case.operation.label} ({phase}): {str(e)[:1500]}")
                counts["failed"] += 1

        return one

    spec = {"name": "fuzzed", "uavs": [{"id": "uav-fz1", "position_m": [500, 0]}]}
    draft = system.api("POST", "/api/v1/missions", spec)["id"]
    known = {"mission_id": draft, "uav_id": "uav-fz1"}
    with_ids = schema.exclude(method="DELETE").include(path_regex="mission_id|uav_id")
    started = time.monotonic()
    covered = call("coverage")
    for operation in (result.ok() for result in schema.get_all_operations()):
        for case in schema.iter_coverage_cases(
            operation,
            generation_modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
            generation_config=schema.config.generation_for(operation=operation),
        ):
            covered(case)
    for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
        _run(schema, mode, FUZZED_PER_MODE // 2, call(mode.value), None)  # any path: mostly unknown ids
        _run(with_ids, mode, FUZZED_PER_MODE // 2, call(mode.value), known)  # a real mission: bodies get judged
    elapsed_s = time.monotonic() - started
    resilience_report(
        {"test": "schemathesis", "role": role or "none", "cases": dict(counts), "seconds": round(elapsed_s, 1),
         "statuses": dict(sorted(statuses.items()))}
    )  # fmt: skip
    assert failures == [], "\n\n".join(failures) + f"\n({counts['failed']} failed in all)"
    assert counts["coverage"] + counts["positive"] + counts["negative"] >= CASES_PER_ROLE, counts
    assert min(counts["positive"], counts["negative"]) >= FUZZED_PER_MODE, counts
    assert not any(s >= 500 for s in statuses), statuses
    assert elapsed_s < TIME_BOUND_S, elapsed_s
