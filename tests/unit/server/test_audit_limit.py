"""AnonymousAuditLimit (server.api.audit): rows of unauthenticated writes per source and in all."""

from __future__ import annotations

import pytest

from server.api.audit import AnonymousAuditLimit


class Clock:
    def __init__(self) -> None:
        self.t_s = 1000.0

    def __call__(self) -> float:
        return self.t_s


def test_each_source_gets_per_source_rows_a_window_and_the_next_row_says_how_many_were_left_out() -> None:
    clock = Clock()
    limit = AnonymousAuditLimit(per_source=3, total=5, window_s=60.0, clock=clock)
    assert [limit.admit("10.0.0.1") for _ in range(5)] == [0, 0, 0, None, None]
    assert [limit.admit("10.0.0.2") for _ in range(2)] == [2, 0]  # its first row reports the two left out
    assert limit.admit("10.0.0.3") is None  # total (5) reached
    assert (limit.writes, limit.suppressed) == (8, 3)
    clock.t_s += 60.0  # a new window
    assert limit.admit("10.0.0.1") == 1
    assert (limit.writes, limit.suppressed) == (9, 3)


def test_sources_beyond_max_sources_count_against_the_total_only() -> None:
    limit = AnonymousAuditLimit(per_source=1, total=4, max_sources=2, clock=Clock())
    assert [limit.admit(f"10.0.0.{i}") for i in range(6)] == [0, 0, 0, 0, None, None]


def test_collect_exports_both_counters() -> None:
    limit = AnonymousAuditLimit(per_source=1, total=1, clock=Clock())
    for _ in range(3):
        limit.admit("a")
    values = {m.name: m.samples[0].value for m in limit.collect()}
    assert values == {"skyring_audit_unauthenticated_writes": 3.0, "skyring_audit_unauthenticated_suppressed": 2.0}


@pytest.mark.parametrize(
    "kw", [{"per_source": 0}, {"per_source": 5, "total": 4}, {"window_s": 0.0}, {"max_sources": 0}]
)
def test_bad_limits_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        AnonymousAuditLimit(**kw)  # type: ignore[arg-type]
