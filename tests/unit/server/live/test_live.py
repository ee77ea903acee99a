"""Live mission metrics, convergence and alerts (server.live.monitor; CONTROL_SPEC §2, §9, §11.12, §12; DESIGN §8).

Known answers: UAVs exactly on the 300 m standoff circle at 90 deg gaps have zero errors; the
spacing conventions are those of sim_core.metrics.spacing_errors (chain e_i per follower, ring
gap errors per slot); separation is checked against an O(n^2) brute force.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

from protocol import Command, UavState
from protocol.mission import MissionSpec
from server.fleet.registry import LinkState
from server.live.monitor import ALERT_KINDS, MissionMonitor, MonitorUpdate
from sim_core.formation import plan_formation
from sim_core.metrics import close_pairs, spacing_errors

StateFactory = Callable[..., UavState]
IDS = ["uav-1", "uav-2", "uav-3", "uav-4"]
RD = 300.0
MID = "m-live"


def _spec(architecture: str = "ring", ids: Sequence[str] = IDS, **fields: Any) -> MissionSpec:
    n = len(ids)
    uavs = [
        {"id": u, "position_m": [500 * math.cos(2 * math.pi * s / n), 500 * math.sin(2 * math.pi * s / n)]}
        for s, u in enumerate(ids)
    ]
    return MissionSpec.model_validate({"architecture": architecture, "uavs": uavs, "ordering": "as_listed", **fields})


def _monitor(
    architecture: str = "ring", ids: Sequence[str] = IDS, spec_fields: Any = None, **kw: Any
) -> MissionMonitor:
    spec = _spec(architecture, ids, **(spec_fields or {}))
    plans = plan_formation(spec.architecture, ids, [2 * math.pi * s / len(ids) for s in range(len(ids))])
    return MissionMonitor(spec, ids, plans, mission_id=MID, **kw)


def _xy(bearing_deg: float, radius_m: float = RD) -> tuple[float, float]:
    b = math.radians(bearing_deg)
    return radius_m * math.cos(b), radius_m * math.sin(b)


def _states(
    make_state: StateFactory,
    bearings_deg: Sequence[float],
    *,
    t_s: float = 0.0,
    radii_m: Sequence[float] | None = None,
    own: bool = True,
    ids: Sequence[str] = IDS,
    **fields: Any,
) -> dict[str, UavState]:
    """States on circles around a target at the origin; ``own``: states of this mission with range/bearing."""
    out = {}
    for s, (u, b) in enumerate(zip(ids, bearings_deg, strict=True)):
        r = RD if radii_m is None else radii_m[s]
        x, y = _xy(b, r)
        extra: dict[str, Any] = dict(t_s=t_s, mode="tracking")
        if own:
            extra.update(mission_id=MID, slot=s, range_m=r, bearing_rad=math.radians(b))
        extra.update(fields)
        out[u] = make_state(u, x, y, **extra)
    return out


def _active(ids: Sequence[str] = IDS) -> dict[str, LinkState]:
    return dict.fromkeys(ids, "active")


def _events(upd: MonitorUpdate, kind: str | None = None) -> list[tuple[str, dict[str, Any]]]:
    return [e for e in upd.events if kind is None or e[1].get("kind") == kind]


SQUARE = [0.0, 90.0, 180.0, 270.0]


# --- radius and spacing ---------------------------------------------------------------------


@pytest.mark.parametrize("architecture", ["ring", "chain"])
@pytest.mark.parametrize("own", [True, False])
def test_on_circle_zero_errors_and_converges_once_after_hold(
    make_state: StateFactory, architecture: str, own: bool
) -> None:
    mon = _monitor(architecture, hold_s=10.0)
    converged_events = []
    for k in range(121):  # t = 5.0 .. 17.0 at 10 Hz
        t = 5.0 + 0.1 * k
        upd = mon.update(_states(make_state, SQUARE, t_s=t, own=own), _active(), t)
        m = upd.metrics
        assert all(abs(v) < 1e-9 for v in m["radius_error_m"].values())
        spacing = m["spacing_error_deg"]
        if architecture == "chain":
            assert spacing["uav-4"] is None  # the leader has no spacing error (§9.1)
            assert all(abs(spacing[u]) < 1e-9 for u in IDS[:3])
        else:
            assert all(abs(v) < 1e-9 for v in spacing.values())
        assert m["radius_error_max_m"] < 1e-9 and m["spacing_error_max_deg"] < 1e-9
        assert m["converged"] is (t >= 15.0 - 1e-9)
        converged_events += [e for e in upd.events if e[0] == "mission.converged"]
        if k == 99:  # t = 14.9: not yet
            assert not converged_events
        if k == 100:  # t = 15.0: hold_s after the start
            assert len(converged_events) == 1
    assert len(converged_events) == 1
    detail = converged_events[0][1]
    assert detail["t_s"] == pytest.approx(5.0)
    assert detail["n_uavs"] == 4 and detail["slot_ids"] == IDS
    assert detail["radius_error_max_m"] < 1e-9 and detail["spacing_error_max_deg"] < 1e-9
    assert upd.metrics["converged_at_s"] == pytest.approx(5.0)


@pytest.mark.parametrize("own", [True, False])
def test_uav_10m_outside_has_radius_error_10(make_state: StateFactory, own: bool) -> None:
    mon = _monitor()
    upd = mon.update(_states(make_state, SQUARE, radii_m=[RD, 310.0, RD, RD], own=own), _active(), 0.0)
    err = upd.metrics["radius_error_m"]
    assert err["uav-2"] == pytest.approx(10.0, abs=1e-9)
    assert err["uav-1"] == pytest.approx(0.0, abs=1e-9)
    assert upd.metrics["radius_error_max_m"] == pytest.approx(10.0, abs=1e-9)
    assert upd.metrics["converged"] is False


def test_own_range_is_used_for_states_of_this_mission(make_state: StateFactory) -> None:
    mon = _monitor()
    states = _states(make_state, SQUARE)
    states["uav-1"] = make_state("uav-1", 300.0, 0.0, mission_id=MID, range_m=305.0, bearing_rad=0.0)
    states["uav-2"] = make_state("uav-2", 0.0, 300.0, mission_id="m-other", range_m=305.0, bearing_rad=1.0)
    err = mon.update(states, _active(), 0.0).metrics["radius_error_m"]
    assert err["uav-1"] == pytest.approx(5.0)  # the agent's own range
    assert err["uav-2"] == pytest.approx(0.0, abs=1e-9)  # another mission: from the spec's target


@pytest.mark.parametrize("architecture", ["ring", "chain"])
@pytest.mark.parametrize("representation", ["0-360", "wrapped"])
def test_gap_of_100_deg_gives_10_deg_for_the_right_uavs(
    make_state: StateFactory, architecture: str, representation: str
) -> None:
    bearings = [0.0, 100.0, 180.0, 270.0]
    if representation == "wrapped":
        bearings = [0.0, 100.0, 180.0, -90.0]
    mon = _monitor(architecture)
    upd = mon.update(_states(make_state, bearings), _active(), 0.0)
    spacing = upd.metrics["spacing_error_deg"]
    # sim_core.metrics convention: chain e_i = wrap(theta_{i+1} - theta_i - theta_d) for followers,
    # ring wrap(g_i - 2 pi/n) for the gap ahead of slot i: both +10 at slot 0, -10 at slot 1.
    ref = np.degrees(spacing_errors(np.radians(bearings), architecture=architecture))
    assert spacing["uav-1"] == pytest.approx(10.0) and spacing["uav-2"] == pytest.approx(-10.0)
    assert spacing["uav-3"] == pytest.approx(0.0, abs=1e-9)
    if architecture == "chain":
        assert spacing["uav-4"] is None
        assert [spacing[u] for u in IDS[:3]] == pytest.approx(list(ref))
    else:
        assert spacing["uav-4"] == pytest.approx(0.0, abs=1e-9)
        assert [spacing[u] for u in IDS] == pytest.approx(list(ref))
    assert upd.metrics["spacing_error_max_deg"] == pytest.approx(10.0)


def test_spacing_unknown_without_the_neighbours_bearing(make_state: StateFactory) -> None:
    mon = _monitor("chain")
    states = _states(make_state, SQUARE)
    del states["uav-3"]
    m = mon.update(states, _active(), 0.0).metrics
    # uav-2 follows the missing uav-3; uav-3 itself is unknown; uav-1 still known
    assert m["spacing_error_deg"]["uav-2"] is None and m["spacing_error_deg"]["uav-3"] is None
    assert m["spacing_error_deg"]["uav-1"] == pytest.approx(0.0, abs=1e-9)
    assert m["radius_error_m"]["uav-3"] is None and m["airspeed_mps"]["uav-3"] is None
    assert m["n_present"] == 3 and m["n_uavs"] == 4


def test_moving_target_radius_at_t(make_state: StateFactory) -> None:
    """Target at (0, 0) moving (5, 0) m/s: at t = 20 s it is at (100, 0) (CONTROL_SPEC §2)."""
    mon = _monitor(spec_fields={"target": {"position_m": [0, 0], "velocity_mps": [5, 0]}})
    states = {
        "uav-1": make_state("uav-1", 400.0, 0.0, t_s=20.0),  # 300 m east of the target at t = 20
        "uav-2": make_state("uav-2", 100.0, 310.0, t_s=20.0),  # 310 m north of it
        # a state of this mission without range: the track at the state's own time (t = 10: (50, 0))
        "uav-3": make_state("uav-3", 50.0, -300.0, t_s=10.0, mission_id=MID),
    }
    m = mon.update(states, _active(), 20.0).metrics
    assert m["radius_error_m"]["uav-1"] == pytest.approx(0.0, abs=1e-9)
    assert m["radius_error_m"]["uav-2"] == pytest.approx(10.0, abs=1e-9)
    assert m["radius_error_m"]["uav-3"] == pytest.approx(0.0, abs=1e-9)
    # a stationary-target monitor would see uav-1 at 400 m
    still = _monitor().update(states, _active(), 20.0).metrics
    assert still["radius_error_m"]["uav-1"] == pytest.approx(100.0)


# --- convergence ---------------------------------------------------------------------------


def test_break_after_convergence_shows_false_without_new_event(make_state: StateFactory) -> None:
    mon = _monitor(hold_s=1.0)
    events = []
    for k in range(60):
        t = 0.1 * k
        radii = [RD, RD + (5.0 if 20 <= k < 25 else 0.0), RD, RD]
        upd = mon.update(_states(make_state, SQUARE, t_s=t, radii_m=radii), _active(), t)
        events += [e for e in upd.events if e[0] == "mission.converged"]
        if 20 <= k < 25:
            assert upd.metrics["converged"] is False
        if k == 50:  # held again for > 1 s since t = 2.5
            assert upd.metrics["converged"] is True
    assert len(events) == 1 and events[0][1]["t_s"] == pytest.approx(0.0)
    assert upd.metrics["converged_at_s"] == pytest.approx(0.0)


def test_missing_or_stale_uav_blocks_convergence(make_state: StateFactory) -> None:
    mon = _monitor(hold_s=0.0)
    states = _states(make_state, SQUARE)
    partial = {u: s for u, s in states.items() if u != "uav-4"}
    assert mon.update(partial, _active(), 0.0).metrics["converged"] is False
    assert mon.update(states, {**_active(), "uav-4": "stale"}, 0.1).metrics["converged"] is False
    upd = mon.update(states, _active(), 0.2)
    assert upd.metrics["converged"] is True
    assert [e[0] for e in upd.events].count("mission.converged") == 1


def test_replan_rearms_convergence_and_clears_alerts_of_removed_uavs(make_state: StateFactory) -> None:
    mon = _monitor(hold_s=1.0)
    links = {**_active(), "uav-4": "lost"}
    first = []
    for k in range(15):
        t = 0.1 * k
        upd = mon.update(_states(make_state, SQUARE, t_s=t), links, t)
        first += upd.events
    # uav-4's link is lost: link alert, and no convergence
    assert [e[1]["uav_ids"] for e in first if e[0] == "alert.raised"] == [["uav-4"]]
    assert not [e for e in first if e[0] == "mission.converged"]
    ids3 = IDS[:3]
    spec3 = _spec("ring", ids3)
    mon.replan(spec3, ids3, plan_formation("ring", ids3, [0.0, 2.1, 4.2]))
    events = []
    for k in range(15, 40):
        t = 0.1 * k
        upd = mon.update(_states(make_state, [0.0, 120.0, 240.0], t_s=t, ids=ids3), links, t)
        events += upd.events
        if k == 15:
            cleared = [e for e in upd.events if e[0] == "alert.cleared"]
            assert len(cleared) == 1 and cleared[0][1]["uav_ids"] == ["uav-4"]
            assert cleared[0][1]["kind"] == "link" and "left the formation" in cleared[0][1]["detail"]
            assert upd.metrics["alerts"] == []
    conv = [e for e in events if e[0] == "mission.converged"]
    assert len(conv) == 1
    assert conv[0][1]["t_s"] == pytest.approx(1.5) and conv[0][1]["slot_ids"] == ids3
    assert conv[0][1]["n_uavs"] == 3
    assert set(upd.metrics["radius_error_m"]) == set(ids3)
    # a second replan re-arms again, even for the same formation
    mon.replan(spec3, ids3, plan_formation("ring", ids3, [0.0, 2.1, 4.2]))
    again = mon.update(_states(make_state, [0.0, 120.0, 240.0], t_s=4.0, ids=ids3), links, 4.0)
    assert again.metrics["converged"] is False and again.metrics["converged_at_s"] is None


def test_a_replan_on_loss_announces_the_lost_link_before_clearing(make_state: StateFactory) -> None:
    """The re-plan comes before any update sees the lost link: the alert says lost, then clears."""
    for links_at_replan, want in (
        ({"uav-4": "lost"}, [("alert.updated", "link lost"), ("alert.cleared", "left the formation")]),
        ({"uav-4": "stale"}, [("alert.cleared", "left the formation")]),  # left for another reason
        (None, [("alert.cleared", "left the formation")]),
    ):
        mon = _monitor()
        up = mon.update(_states(make_state, SQUARE, t_s=0.0), {**_active(), "uav-4": "stale"}, 0.0)
        assert [(e[0], e[1]["detail"]) for e in up.events] == [("alert.raised", "link stale")]
        ids3 = IDS[:3]
        mon.replan(_spec("ring", ids3), ids3, plan_formation("ring", ids3, [0.0, 2.1, 4.2]), links=links_at_replan)
        up = mon.update(_states(make_state, [0.0, 120.0, 240.0], t_s=0.1, ids=ids3), _active(), 0.1)
        assert [(e[0], e[1]["detail"]) for e in up.events] == want
        assert all(e[1]["uav_ids"] == ["uav-4"] and e[1]["kind"] == "link" for e in up.events)


# --- alerts --------------------------------------------------------------------------------


def _pair_states(make_state: StateFactory, dx_m: float, dz_m: float = 0.0) -> dict[str, UavState]:
    """uav-1 and uav-2 dx_m apart horizontally, dz_m vertically; the others far away."""
    return {
        "uav-1": make_state("uav-1", 300.0, 0.0, z_m=120.0),
        "uav-2": make_state("uav-2", 300.0, dx_m, z_m=120.0 + dz_m),
        "uav-3": make_state("uav-3", -300.0, 0.0, z_m=120.0),
        "uav-4": make_state("uav-4", 0.0, -300.0, z_m=120.0),
    }


def test_separation_alert_for_40m_same_altitude_not_with_40m_vertical(make_state: StateFactory) -> None:
    mon = _monitor()
    upd = mon.update(_pair_states(make_state, 40.0, 0.0), _active(), 0.0)
    raised = [e for e in upd.events if e[0] == "alert.raised"]
    assert len(raised) == 1
    d = raised[0][1]
    assert d["kind"] == "separation" and d["uav_ids"] == ["uav-1", "uav-2"]
    assert d["horizontal_m"] == pytest.approx(40.0) and d["t_s"] == 0.0 and d["detail"]
    assert upd.metrics["min_separation_m"] == pytest.approx(40.0)
    assert [a["kind"] for a in upd.metrics["alerts"]] == ["separation"]

    layered = _monitor().update(_pair_states(make_state, 40.0, 40.0), _active(), 0.0)
    assert layered.events == [] and layered.metrics["alerts"] == []
    assert layered.metrics["min_separation_m"] == pytest.approx(40.0)  # horizontal metric regardless


def test_separation_hysteresis(make_state: StateFactory) -> None:
    mon = _monitor()
    seq = [
        (40.0, "raised"),
        (45.0, None),
        (54.0, None),
        (40.0, None),
        (56.0, "cleared"),
        (52.0, None),
        (45.0, "raised"),
    ]
    for k, (dx, expect) in enumerate(seq):
        upd = mon.update(_pair_states(make_state, dx), _active(), 0.1 * k)
        kinds = [e[0] for e in upd.events]
        assert kinds == ([] if expect is None else [f"alert.{expect}"]), (dx, kinds)
    # vertical: raised at 0, kept at 32 m (< 1.1 V = 33 m), cleared at 34 m
    mon = _monitor()
    for k, (dz, expect) in enumerate([(0.0, "raised"), (32.0, None), (34.0, "cleared")]):
        upd = mon.update(_pair_states(make_state, 20.0, dz), _active(), 0.1 * k)
        assert [e[0] for e in upd.events] == ([] if expect is None else [f"alert.{expect}"])


def test_configurable_separation(make_state: StateFactory) -> None:
    mon = _monitor(separation_horizontal_m=30.0, separation_vertical_m=10.0)
    assert mon.update(_pair_states(make_state, 40.0), _active(), 0.0).events == []
    assert len(mon.update(_pair_states(make_state, 25.0, 5.0), _active(), 0.1).events) == 1


def test_constraint_alert_raised_once_and_cleared_after_clear_time(make_state: StateFactory) -> None:
    mon = _monitor(clear_after_s=2.0)
    states = _states(make_state, SQUARE)
    states["uav-2"] = make_state("uav-2", *_xy(90.0), airspeed_mps=31.0, mode="tracking")
    states["uav-3"] = make_state(
        "uav-3", *_xy(180.0), airspeed_mps=30.0 + 1e-9, mode="tracking"
    )  # within the tolerance
    upd = mon.update(states, _active(), 0.0)
    raised = [e[1] for e in upd.events if e[0] == "alert.raised"]
    assert [(d["kind"], d["uav_ids"]) for d in raised] == [("constraint", ["uav-2"])]
    assert "airspeed" in raised[0]["detail"] and raised[0]["airspeed_mps"] == 31.0
    for k in range(1, 10):  # still violating: no spam
        assert mon.update(states, _active(), 0.1 * k).events == []
    states["uav-2"] = make_state("uav-2", *_xy(90.0), airspeed_mps=20.0, mode="tracking")
    for k in range(10, 29):  # back in range since t = 1.0: cleared only at t = 3.0
        assert mon.update(states, _active(), 0.1 * k).events == [], k
    upd = mon.update(states, _active(), 3.0)
    assert [(e[0], e[1]["kind"]) for e in upd.events] == [("alert.cleared", "constraint")]
    assert upd.metrics["alerts"] == []


def test_turn_rate_constraint(make_state: StateFactory) -> None:
    mon = _monitor()
    states = _states(make_state, SQUARE)
    states["uav-1"] = make_state("uav-1", *_xy(0.0), turn_rate_radps=-0.31, mode="tracking")
    states["uav-4"] = make_state("uav-4", *_xy(270.0), airspeed_mps=9.0, mode="tracking")
    upd = mon.update(states, _active(), 0.0)
    got = {tuple(e[1]["uav_ids"]): e[1]["detail"] for e in upd.events if e[1]["kind"] == "constraint"}
    assert set(got) == {("uav-1",), ("uav-4",)}
    assert "turn rate" in got[("uav-1",)] and "below min" in got[("uav-4",)]


def test_link_alert_for_stale_uav(make_state: StateFactory) -> None:
    mon = _monitor(clear_after_s=1.0)
    states = _states(make_state, SQUARE)
    upd = mon.update(states, {**_active(), "uav-3": "stale"}, 0.0)
    assert [(e[0], e[1]["kind"], e[1]["uav_ids"], e[1]["link"]) for e in upd.events] == [
        ("alert.raised", "link", ["uav-3"], "stale")
    ]
    assert "stale" in upd.events[0][1]["detail"]
    upd = mon.update(states, {**_active(), "uav-3": "lost"}, 0.1)  # escalates: announced once
    assert [(e[0], e[1]["kind"], e[1]["uav_ids"], e[1]["link"], e[1]["detail"], e[1]["raised_at_s"], e[1]["t_s"])
            for e in upd.events] == [("alert.updated", "link", ["uav-3"], "lost", "link lost", 0.0, 0.1)]  # fmt: skip
    assert upd.metrics["alerts"][0]["link"] == "lost" and upd.metrics["alerts"][0]["detail"] == "link lost"
    assert mon.update(states, {**_active(), "uav-3": "lost"}, 0.2).events == []  # still lost: nothing new
    assert mon.update(states, _active(), 0.5).events == []
    upd = mon.update(states, _active(), 1.2)  # 1 s after it was last seen lost
    assert [(e[0], e[1]["kind"]) for e in upd.events] == [("alert.cleared", "link")]
    # a UAV the registry does not know: no information, no alert
    assert mon.update(states, {}, 1.3).events == []


def test_degraded_alert(make_state: StateFactory) -> None:
    mon = _monitor(clear_after_s=0.0)
    states = _states(make_state, SQUARE)
    states["uav-1"] = make_state("uav-1", *_xy(0.0), degraded=True)
    upd = mon.update(states, _active(), 0.0)
    assert [(e[0], e[1]["kind"], e[1]["uav_ids"]) for e in upd.events] == [("alert.raised", "degraded", ["uav-1"])]
    assert all(mon.update(states, _active(), 0.1 * k).events == [] for k in range(1, 30))
    states["uav-1"] = make_state("uav-1", *_xy(0.0))
    upd = mon.update(states, _active(), 3.1)
    assert [(e[0], e[1]["kind"]) for e in upd.events] == [("alert.cleared", "degraded")]


def test_states_outside_the_formation_are_ignored(make_state: StateFactory) -> None:
    mon = _monitor()
    states = _states(make_state, SQUARE)
    states["uav-9"] = make_state("uav-9", *_xy(0.0), degraded=True, airspeed_mps=40.0)
    upd = mon.update(states, {**_active(), "uav-9": "lost"}, 0.0)
    assert upd.events == [] and "uav-9" not in upd.metrics["radius_error_m"]
    assert upd.metrics["min_separation_m"] == pytest.approx(RD * math.sqrt(2))


def test_metrics_and_events_are_json_ready(make_state: StateFactory) -> None:
    mon = _monitor("chain", hold_s=0.0)
    states = _states(make_state, SQUARE, degraded=True)
    states["uav-2"] = make_state("uav-2", 0.0, 0.0)  # on the target: no bearing
    del states["uav-3"]
    upd = mon.update(states, {"uav-1": "stale"}, 0.0)
    json.dumps(upd.metrics, allow_nan=False)
    json.dumps(upd.events, allow_nan=False)
    m = upd.metrics
    expected = {
        "t_s",
        "n_uavs",
        "n_present",
        "radius_error_m",
        "spacing_error_deg",
        "radius_error_max_m",
        "spacing_error_max_deg",
        "airspeed_mps",
        "link",
        "min_separation_m",
        "converged",
        "converged_at_s",
        "alerts",
    }
    assert set(m) == expected
    assert m["link"] == {"uav-1": "stale", "uav-2": None, "uav-3": None, "uav-4": None}
    assert m["spacing_error_deg"]["uav-2"] is None and m["spacing_error_deg"]["uav-1"] is None
    assert m["radius_error_m"]["uav-2"] == pytest.approx(-RD)
    assert {a["kind"] for a in m["alerts"]} <= set(ALERT_KINDS)
    # one UAV: no pairs, no spacing
    one = _monitor(ids=["uav-1"]).update({"uav-1": make_state("uav-1", 300.0, 0.0)}, {}, 0.0)
    json.dumps(one.metrics, allow_nan=False)
    assert one.metrics["min_separation_m"] is None and one.metrics["spacing_error_max_deg"] is None
    empty = _monitor().update({}, {}, 0.0).metrics
    json.dumps(empty, allow_nan=False)
    assert empty["radius_error_max_m"] is None and empty["converged"] is False


def test_invalid_formation_is_refused() -> None:
    spec = _spec("ring")
    plans = plan_formation("ring", IDS)
    with pytest.raises(ValueError, match="plan"):
        MissionMonitor(spec, list(reversed(IDS)), plans)
    with pytest.raises(ValueError, match="plans for"):
        MissionMonitor(spec, IDS, plans[:3])
    with pytest.raises(ValueError, match="separation_horizontal_m"):
        MissionMonitor(spec, IDS, plans, separation_horizontal_m=0.0)
    with pytest.raises(ValueError, match="t_s"):
        MissionMonitor(spec, IDS, plans).update({}, {}, math.nan)


# --- separation search against brute force --------------------------------------------------


def _brute_min_sep(x: np.ndarray, y: np.ndarray) -> float:
    """O(n^2) reference: the smallest distance over all pairs i < j."""
    d2 = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
    return float(np.sqrt(d2[np.triu_indices(x.shape[0], 1)].min()))


def _brute_pairs(x: np.ndarray, y: np.ndarray, z: np.ndarray, h: float, v: float) -> set[tuple[int, int]]:
    d2 = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
    close = (d2 < h * h) & (np.abs(z[:, None] - z[None, :]) < v)
    i, j = np.nonzero(np.triu(close, 1))
    return set(zip(i.tolist(), j.tolist(), strict=True))


@pytest.mark.parametrize(
    ("n", "layout"),
    [
        (2, "random"),
        (3, "random"),
        (300, "random"),
        (2000, "random"),
        (2000, "circle"),
        (400, "line"),
        (50, "dupes"),
        (60, "sparse"),  # min separation far above the alert distance
        (2000, "sparse"),
        (200, "stripes"),  # the nearest pair is 10 places apart in x order, beyond the first block
    ],
)
def test_close_pairs_match_brute_force(n: int, layout: str) -> None:
    rng = np.random.default_rng(n)
    if layout == "random":
        x, y = rng.uniform(-1000, 1000, n), rng.uniform(-1000, 1000, n)
    elif layout == "circle":
        b = rng.uniform(0, 2 * math.pi, n)
        x, y = 300 * np.cos(b), 300 * np.sin(b)
    elif layout == "sparse":
        x, y = rng.uniform(-1e5, 1e5, n), rng.uniform(-2e5, 2e5, n)
    elif layout == "stripes":
        k = np.arange(n, dtype=np.float64)
        x, y = 7.0 * k, 100.0 * (k % 10)
    elif layout == "line":  # all on one vertical line: the sort axis must be y
        x, y = np.full(n, 7.0), rng.uniform(-5000, 5000, n)
    else:
        x, y = rng.integers(0, 5, n).astype(float) * 20, rng.integers(0, 5, n).astype(float) * 20
    z = rng.uniform(100, 200, n)
    min_sep, i, j = close_pairs(x, y, z, horizontal_m=50.0, vertical_m=30.0)
    assert min_sep == pytest.approx(float(_brute_min_sep(x, y)), rel=1e-12, abs=1e-12)
    got = list(zip(i.tolist(), j.tolist(), strict=True))
    assert len(got) == len(set(got))  # each pair once
    assert set(got) == _brute_pairs(x, y, z, 50.0, 30.0)


def test_2000_uav_monitor_min_separation_matches_brute_force(make_state: StateFactory) -> None:
    n = 2000
    ids = [f"uav-{k}" for k in range(n)]
    rng = np.random.default_rng(7)
    x, y, z = rng.uniform(-3000, 3000, n), rng.uniform(-3000, 3000, n), rng.uniform(100, 400, n)
    mon = _monitor("chain", ids=ids)
    states = {u: make_state(u, float(x[k]), float(y[k]), z_m=float(z[k])) for k, u in enumerate(ids)}
    upd = mon.update(states, _active(ids), 0.0)
    assert upd.metrics["min_separation_m"] == pytest.approx(float(_brute_min_sep(x, y)), rel=1e-12)
    pairs = {tuple(sorted((int(a[4:]), int(b[4:])))) for a, b in (e[1]["uav_ids"] for e in upd.events)}
    assert pairs == _brute_pairs(x, y, z, 50.0, 30.0)
    assert len(upd.metrics["alerts"]) == len(pairs) > 0
    json.dumps(upd.metrics, allow_nan=False)


def test_states_of_different_times_are_aligned_before_spacing_errors(make_state: StateFactory) -> None:
    """Latest states up to one publish period apart: each is advanced with its angular rate.

    Four UAVs exactly 90 deg apart at t = 100 s orbiting CCW at 20 m/s on the 300 m circle; the
    state of the second one is 0.1 s old, so it reports its bearing 0.1 * 20/300 rad = 0.38 deg
    earlier. Aligned, every spacing error is 0 (within the linearisation, 1e-3 deg)."""
    mon = _monitor()
    omega = 20.0 / RD
    states = {}
    for s, (u, b_deg) in enumerate(zip(IDS, (0.0, 90.0, 180.0, 270.0), strict=True)):
        t = 100.0 - (0.1 if s == 1 else 0.0)
        b = math.radians(b_deg) - (omega * 0.1 if s == 1 else 0.0)
        x, y = RD * math.cos(b), RD * math.sin(b)
        vx, vy = -20.0 * math.sin(b), 20.0 * math.cos(b)
        states[u] = make_state(
            u, x, y, t_s=t, mode="tracking", mission_id=MID, slot=s, range_m=RD, bearing_rad=b, vx_mps=vx, vy_mps=vy
        )
    m = mon.update(states, _active(), 100.0).metrics
    assert m["spacing_error_max_deg"] < 1e-3
    assert max(abs(v) for v in m["radius_error_m"].values()) < 1e-3


def test_a_vehicle_parked_until_t0_is_not_a_constraint_violation(make_state: StateFactory) -> None:
    """Before the mission epoch the agents hold their vehicles at the start point (mode assigned,
    airspeed 0): no alert; the same airspeed while tracking is one."""
    mon = _monitor()
    parked = _states(make_state, [0, 90, 180, 270], t_s=-10.0, mode="assigned", airspeed_mps=0.0)
    assert _events(mon.update(parked, _active(), -10.0), "constraint") == []
    flying = _states(make_state, [0, 90, 180, 270], t_s=1.0, airspeed_mps=0.0)
    raised = _events(mon.update(flying, _active(), 1.0), "constraint")
    assert [d["uav_ids"] for _, d in raised] == [[u] for u in IDS]


def test_alert_book_on_its_own_separation_hysteresis_and_link_updates() -> None:
    """server.live.alerts.AlertBook without a monitor: raise < H, keep up to 1.1 H, clear beyond;
    a link going stale -> lost is an alert.updated; leaving the formation clears."""
    from server.live.alerts import AlertBook, Event

    book = AlertBook(
        separation_horizontal_m=50.0, separation_vertical_m=30.0, constraint_tolerance=0.0, clear_after_s=2.0
    )
    book.set_formation(["a", "b"])
    present = np.array([True, True])
    z = np.array([100.0, 110.0])
    out: list[Event] = []
    for t, gap, kinds in ((0.0, 40.0, ["alert.raised"]), (1.0, 54.0, []), (2.0, 56.0, ["alert.cleared"])):
        out.clear()
        sep = book.update_separation(np.array([0.0, gap]), np.zeros(2), z, present, t, out)
        assert sep == gap and [e[0] for e in out] == kinds
    out.clear()
    book.update_links(["stale", None], 3.0, out)
    book.update_links(["lost", None], 3.5, out)
    assert [(e[0], e[1]["link"]) for e in out] == [("alert.raised", "stale"), ("alert.updated", "lost")]
    assert [a["kind"] for a in book.raised()] == ["link"]
    out.clear()
    book.set_formation(["b"])
    book.drop_departed(None, 4.0, out)
    assert [(e[0], e[1]["uav_ids"], e[1]["detail"]) for e in out] == [("alert.cleared", ["a"], "left the formation")]
    assert book.raised() == []


def test_a_started_vehicle_parked_until_t0_is_not_a_violation(make_state: StateFactory) -> None:
    """Once started (mode tracking) an agent still holds its vehicle at the start point until t0 and
    publishes airspeed and turn rate 0 at t_s < 0: no alert. A state of another mission, or one
    flying before t0 at 0 m/s airspeed, is judged."""
    mon = _monitor()
    parked = _states(make_state, SQUARE, t_s=-0.3, airspeed_mps=0.0, turn_rate_radps=0.0)
    assert _events(mon.update(parked, _active(), -0.3), "constraint") == []
    turning = _states(make_state, SQUARE, t_s=-0.2, airspeed_mps=0.0, turn_rate_radps=0.5)
    assert len(_events(mon.update(turning, _active(), -0.2), "constraint")) == 4


def test_a_clean_start_as_the_agents_fly_it_raises_no_alert() -> None:
    """The paper's 4-UAV ring flown by the agent's own engine and state builder (uav_agent), started
    with t0 1 s ahead, every published state fed to the monitor: no alert from before t0 to 5 s after
    (it raised one constraint alert per UAV, "airspeed 0.00 m/s below min", just before t0)."""
    from protocol.mission import layout
    from protocol.presets import load_preset
    from sim_core.formation import plan_formation
    from uav_agent.engine import EngineConfig, EngineStats, advance
    from uav_agent.host import AgentHost
    from uav_agent.swarm import plan_assignments
    from uav_agent.vehicle import Sample, Vehicle

    spec = load_preset("paper-4uav-ring")
    plans = plan_formation(*layout(spec))
    mon = MissionMonitor(spec, [p.uav_id for p in plans], plans, mission_id="m-clean")
    now_ns = 1_800_000_000_000_000_000
    t0_ns = now_ns + 1_000_000_000
    vehicles = {u.id: Vehicle(u.id, u.position_m[0], u.position_m[1], u.heading_rad, parked=True) for u in spec.uavs}
    for uav_id, cmd in plan_assignments(spec, mission_id="m-clean", t0_ns=t0_ns, time_scale=1.0, target_id="t"):
        v = vehicles[uav_id]
        assert v.handle(cmd, now_ns, dt_s=0.05) == (True, "")
        start = Command(op="start", command_id=f"s-{uav_id}", stamp_ns=now_ns, t_s=0.0, mission_id="m-clean")
        assert v.handle(start, now_ns, dt_s=0.05) == (True, "") and v.mode == "tracking"
    cfg, stats = EngineConfig(), EngineStats()
    latest: dict[str, UavState] = {}
    host = AgentHost.__new__(AgentHost)  # state_of reads only the vehicle: no session needed
    events: list[tuple[str, dict[str, Any]]] = []
    seen_t: list[float] = []

    def on_due(v: Vehicle) -> None:
        st = latest[v.uav_id] = host.state_of(v, now_ns)
        seen_t.append(st.t_s)
        sample = Sample(st.x_m, st.y_m, st.vx_mps, st.vy_mps, st.t_s, st.seq, now_ns * 1e-9)
        for w in vehicles.values():  # what the agents' neighbour subscriptions deliver (DESIGN §1)
            if w.mission is not None and v.uav_id in w.mission.neighbour_ids:
                w.neighbours[v.uav_id] = sample

    while now_ns < t0_ns + 5_000_000_000:
        now_ns += 20_000_000
        advance(list(vehicles.values()), now_ns, now_ns * 1e-9, cfg, stats, on_due)
        if len(latest) == len(vehicles) and now_ns % 100_000_000 == 0:
            events += mon.update(latest, dict.fromkeys(latest, "active"), (now_ns - t0_ns) * 1e-9).events
    assert min(seen_t) < 0.0 < max(seen_t)  # parked states before t0 were fed, and flying ones after
    assert [e for e in events if e[0].startswith("alert.")] == []
