"""sim_core.formation: slots, neighbours, ring gaps, re-planning (CONTROL_SPEC §9, DESIGN §3)."""

import math

import pytest

from protocol.mission import layout
from protocol.presets import load_preset
from sim_core.formation import graph_of, insert_by_bearing, plan_formation, without


def test_chain_plan_leader_last() -> None:
    plans = plan_formation(*layout(load_preset("paper-4uav-chain")))
    assert [(p.uav_id, p.slot, p.neighbour_ids) for p in plans] == [
        ("uav-1", 0, ("uav-2",)),
        ("uav-2", 1, ("uav-3",)),
        ("uav-3", 2, ("uav-4",)),
        ("uav-4", 3, ()),
    ]
    assert all(p.spacing_rad == pytest.approx(math.pi / 2) for p in plans)
    assert all(p.gap_prev_rad is None for p in plans)


def test_ring_plan_gaps_sum_to_two_pi_and_match_neighbours() -> None:
    plans = plan_formation(*layout(load_preset("paper-4uav-ring")))
    assert [p.uav_id for p in plans] == ["uav-1", "uav-3", "uav-2", "uav-4"]
    assert plans[0].neighbour_ids == ("uav-4", "uav-3")
    assert sum(p.gap_next_rad or 0.0 for p in plans) == pytest.approx(2 * math.pi)
    for a, b in zip(plans, plans[1:] + plans[:1], strict=True):  # a's next gap is b's previous gap
        assert a.gap_next_rad == pytest.approx(b.gap_prev_rad)


def test_two_uav_ring_and_single() -> None:
    two = plan_formation("ring", ["a", "b"], [0.0, 1.0])
    assert [p.neighbour_ids for p in two] == [("b",), ("a",)]
    assert (two[0].gap_next_rad or 0.0) + (two[0].gap_prev_rad or 0.0) == pytest.approx(2 * math.pi)
    assert plan_formation("ring", ["a"])[0].neighbour_ids == ()
    with pytest.raises(ValueError, match="unique"):
        plan_formation("chain", ["a", "a"])


def test_replan_on_loss_relinks_and_respaces() -> None:
    ids = without(["u1", "u2", "u3", "u4"], ["u3"])
    assert ids == ["u1", "u2", "u4"]
    chain = plan_formation("chain", ids)
    assert chain[1].neighbour_ids == ("u4",) and chain[0].spacing_rad == pytest.approx(2 * math.pi / 3)
    ring = graph_of("ring", ids)
    assert ring.neighbour_ids("u1") == ["u2", "u4"]


def test_insert_by_bearing() -> None:
    b = {"u1": 0.1, "u2": 2.0, "u3": 4.0, "new": 3.0}
    assert insert_by_bearing(["u1", "u2", "u3"], b, "new") == ["u1", "u2", "new", "u3"]
    b["new"] = -0.5  # 5.78 rad: after u3
    assert insert_by_bearing(["u1", "u2", "u3"], b, "new") == ["u1", "u2", "u3", "new"]
    with pytest.raises(ValueError, match="already"):
        insert_by_bearing(["u1"], {"u1": 0.0}, "u1")
