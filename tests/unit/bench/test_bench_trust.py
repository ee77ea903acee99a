"""bench/trust.py's accounting (issue 15's benchmark): the station's CPU per state counts the server
and its storage worker only, and a run that lost, dropped or quarantined a genuine state never counts."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import pytest


def row(**over: Any) -> dict[str, Any]:
    base = {
        "lost": 0, "dropped": 0, "quarantined": 0, "sent_per_s": 20_000, "rate_target_per_s": 20_000,
        "cpu_share_of_one_core": {"server": 0.6, "server/child-0": 0.3, "publisher-0": 0.5, "bench": 0.05},
    }  # fmt: skip
    return {**base, **over}


def test_the_station_cost_is_the_server_and_its_worker_per_state_sent(trust: ModuleType) -> None:
    # 0.9 core for 20 000 states/s: 45 us per state; the publishers and the bench are not the station
    assert trust.station_us_per_state(row()) == pytest.approx(45.0)


@pytest.mark.parametrize(
    ("over", "why"),
    [
        ({"lost": 3}, "lost 3, dropped 0"),
        ({"dropped": 1}, "lost 0, dropped 1"),
        ({"quarantined": 2}, "2 genuine states quarantined"),
        ({"sent_per_s": 19_000}, "sent 19000/s of 20000/s"),
        ({"error": "RuntimeError: the server did not judge 2000 UAVs lost"}, "RuntimeError: the server did not"),
    ],
)
def test_a_run_that_is_not_clean_does_not_count(trust: ModuleType, over: dict[str, Any], why: str) -> None:
    assert trust.clean(row()) is None
    got = trust.clean(row(**over))
    assert got is not None and got.startswith(why)
