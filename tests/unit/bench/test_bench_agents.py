"""bench/agents.py: the rings of ``--missions K`` (their slices of the host's vehicles)."""

from __future__ import annotations

from types import ModuleType

import pytest


def test_missions_split_the_vehicles_into_consecutive_rings_of_near_equal_size(agents: ModuleType) -> None:
    assert agents.mission_slices(1000, 1) == [(0, 1000)]
    assert agents.mission_slices(1000, 5) == [(0, 200), (200, 200), (400, 200), (600, 200), (800, 200)]
    assert agents.mission_slices(7, 3) == [(0, 3), (3, 2), (5, 2)]
    for n, k in ((1000, 7), (501, 250), (9, 4)):
        s = agents.mission_slices(n, k)
        assert sum(c for _, c in s) == n and all(c >= 2 for _, c in s)
        assert [f for f, _ in s] == [sum(c for _, c in s[:i]) for i in range(k)]


@pytest.mark.parametrize(("n", "k"), [(1000, 0), (1000, 501), (10, -1)])
def test_impossible_mission_counts_are_refused_with_the_range(agents: ModuleType, n: int, k: int) -> None:
    with pytest.raises(ValueError, match=rf"--missions must be in \[1, {n // 2}\] for {n} vehicles"):
        agents.mission_slices(n, k)


def test_a_ring_spec_names_the_host_s_own_vehicles(agents: ModuleType) -> None:
    spec = agents.ring_spec(3, 200)
    assert [u.id for u in spec.uavs] == ["b-201", "b-202", "b-203"]
    assert spec.uavs[0].position_m == (1000.0, 150.0 * 200)
