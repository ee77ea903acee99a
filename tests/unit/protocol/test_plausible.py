"""The plausibility judge (protocol.plausible, issue 15): each kind at its boundary, reordering,
mission and mode changes, and how an agent restart is followed while a lying source never is."""

from __future__ import annotations

import math

import pytest

from protocol.messages import UavState
from protocol.plausible import (
    FLEET_LIMITS,
    Fix,
    PlausibilityLimits,
    PlausibilityTracker,
    fix_of,
    judge,
    limits_for,
)

# the paper's limits (DESIGN §3 example): 30 m/s airspeed max, 0.3 rad/s, no wind, real time
LIM = limits_for(airspeed_max_mps=30.0, turn_rate_max_radps=0.3, time_scale=1.0)
STAMP0 = 1_700_000_000_000_000_000


def fix(
    seq: int,
    t_s: float,
    x_m: float = 300.0,
    y_m: float = 0.0,
    *,
    heading_rad: float = 0.0,
    stamp_s: float | None = None,
    received_s: float | None = None,
    mission_id: str | None = "m1",
    mode: str = "tracking",
) -> Fix:
    """A state at mission ``t_s``; its stamp and receipt follow the mission clock unless given."""
    stamp = t_s if stamp_s is None else stamp_s
    recv = t_s if received_s is None else received_s
    return Fix(seq, t_s, STAMP0 + round(stamp * 1e9), x_m, y_m, heading_rad, mission_id, mode, recv)


def test_the_mission_limits_add_the_wind_to_the_largest_airspeed() -> None:
    lim = limits_for(airspeed_max_mps=30.0, turn_rate_max_radps=0.3, wind_mps=(3.0, 4.0), time_scale=5.0)
    assert lim.speed_max_mps == 35.0 and lim.turn_rate_max_radps == 0.3 and lim.time_scale == 5.0


def test_a_genuine_step_is_accepted() -> None:
    # 0.1 s at 20 m/s while turning at 0.3 rad/s: the paper's vehicle between two states
    prev = fix(10, 5.0, 300.0, 0.0, heading_rad=1.0)
    new = fix(11, 5.1, 300.0 + 2.0 * math.cos(1.0), 2.0 * math.sin(1.0), heading_rad=1.03)
    assert judge(prev, new, LIM) is None


def test_speed_boundary_is_margin_times_the_largest_ground_speed_plus_slack() -> None:
    prev = fix(10, 5.0)
    allowed = LIM.margin * LIM.speed_max_mps * 1.0 + LIM.slack_m  # 1.5 * 30 * 1 s + 5 m = 50 m
    assert allowed == 50.0
    assert judge(prev, fix(11, 6.0, 300.0 + 49.9), LIM) is None
    assert judge(prev, fix(11, 6.0, 300.0 + 50.1), LIM) == "speed"
    # the spoof: uav-1 at (5000, 0) a tenth of a second later
    assert judge(prev, fix(11, 5.1, 5000.0, 0.0), LIM) == "speed"


def test_turn_boundary_is_margin_times_the_turn_rate_plus_slack() -> None:
    prev = fix(10, 5.0, heading_rad=3.1)
    allowed = LIM.margin * LIM.turn_rate_max_radps * 0.1 + LIM.turn_slack_rad  # 0.095 rad in 0.1 s
    # across the +-pi wrap: 3.1 -> 3.1 + 0.09 (written as -3.09...) is a small turn
    assert judge(prev, fix(11, 5.1, 302.0, heading_rad=3.1 + allowed - 0.005 - 2 * math.pi), LIM) is None
    assert judge(prev, fix(11, 5.1, 302.0, heading_rad=3.1 + allowed + 0.005), LIM) == "turn"
    # after long enough any heading is possible (the bound reaches pi): not judged
    assert judge(prev, fix(11, 12.0, 300.0, heading_rad=3.1 + math.pi), LIM) is None


def test_seq_back_beyond_the_window_only() -> None:
    prev = fix(500, 50.0)
    assert judge(prev, fix(400, 50.0), LIM) is None  # 100 back: a late duplicate, inside the window
    assert judge(prev, fix(399, 50.0), LIM) == "seq_back"


def test_a_reordered_state_is_judged_with_the_absolute_interval() -> None:
    prev = fix(500, 50.0)
    assert judge(prev, fix(499, 49.9, 298.0), LIM) is None
    assert judge(prev, fix(499, 49.9, 5000.0), LIM) == "speed"


def test_time_jump_of_t_s_against_the_stamps() -> None:
    prev = fix(10, 5.0)
    # forward: t_s ran 2 s (time_jump_s) ahead of the stamps' 0.1 s
    assert judge(prev, fix(11, 5.0 + 0.1 + 1.9, stamp_s=5.1, received_s=5.1), LIM) is None
    assert judge(prev, fix(11, 5.0 + 0.1 + 2.1, stamp_s=5.1, received_s=5.1), LIM) == "time_jump"
    # backward on a newer seq
    assert judge(prev, fix(11, 2.9, stamp_s=5.1, received_s=5.1), LIM) == "time_jump"
    assert judge(prev, fix(11, 3.1, stamp_s=5.1, received_s=5.1), LIM) is None


def test_time_jump_of_the_stamps_against_the_receipt_clock() -> None:
    prev = fix(10, 5.0)
    assert judge(prev, fix(11, 5.1, stamp_s=5.1 + 4.9, received_s=5.1), LIM) is None
    assert judge(prev, fix(11, 5.1, stamp_s=5.1 + 5.1, received_s=5.1), LIM) == "time_jump"
    assert judge(prev, fix(11, 5.1, stamp_s=5.0 - 5.1, received_s=5.1), LIM) == "time_jump"


def test_a_catching_up_agent_sends_states_with_one_stamp() -> None:
    # a 1 s stall, then ten states published in one loop pass with the same stamp (uav_agent.engine)
    prev = fix(10, 5.0)
    t = 5.0
    for k in range(1, 11):
        t += 0.1
        new = fix(10 + k, t, 300.0 + 2.0 * k, stamp_s=6.0, received_s=6.0)
        assert judge(prev, new, LIM) is None
        prev = new


def test_the_time_scale_scales_the_stamps() -> None:
    fast = limits_for(airspeed_max_mps=30.0, turn_rate_max_radps=0.3, time_scale=10.0)
    prev = fix(10, 50.0, stamp_s=5.0, received_s=5.0)
    # 3 mission s in 0.3 wall s: ten times real time
    assert judge(prev, fix(11, 53.0, 360.0, stamp_s=5.3, received_s=5.3), fast) is None
    assert judge(prev, fix(11, 53.0, 360.0, stamp_s=5.3, received_s=5.3), LIM) == "time_jump"


def test_a_new_mission_or_mode_may_move_the_clock_but_not_the_aircraft() -> None:
    idle = fix(10, 1.8e9, 300.0, mission_id=None, mode="idle", stamp_s=5.0, received_s=5.0)
    assigned = fix(11, -3.0, 301.0, mission_id="m1", mode="assigned", stamp_s=5.1, received_s=5.1)
    assert judge(idle, assigned, LIM) is None
    far = fix(11, -3.0, 600.0, mission_id="m1", mode="assigned", stamp_s=5.1, received_s=5.1)
    assert judge(idle, far, LIM) == "speed"


def test_the_tracker_keeps_the_baseline_through_a_spoof_burst() -> None:
    tr = PlausibilityTracker()
    t = 10.0
    kinds = []
    for k in range(100):
        t += 0.1
        assert tr.check("uav-1", fix(k, t, 300.0 + 2.0 * k), LIM) is None
        if k >= 20 and k < 70:  # 50 spoofs between the genuine states, consistent among themselves
            kinds.append(tr.check("uav-1", fix(k + 1, t + 0.01, 5000.0, 0.0), LIM))
    assert kinds == ["speed"] * 50
    assert tr.quarantined == {"speed": 50} and tr.restarts == 0


def test_a_burst_of_spoofs_never_becomes_the_baseline_while_the_genuine_source_publishes() -> None:
    tr = PlausibilityTracker()
    assert tr.check("uav-1", fix(0, 1.0), LIM) is None
    # 50 self-consistent spoofs received at once, right after a genuine state
    for k in range(50):
        assert tr.check("uav-1", fix(1 + k, 1.0 + 0.1 * k, 5000.0, received_s=1.05), LIM) == "speed"
    assert tr.check("uav-1", fix(1, 1.1, 302.0), LIM) is None  # the genuine one goes on


def test_an_agent_restart_is_followed_after_silence() -> None:
    tr = PlausibilityTracker()
    for k in range(300):
        assert tr.check("uav-1", fix(k, 0.1 * k, 300.0), LIM) is None
    # the agent restarts: 2 s of silence, then seq from 0 again at the same clock and place
    assert tr.check("uav-1", fix(0, 32.0, 300.0), LIM) is None
    assert tr.restarts == 1 and not tr.quarantined
    assert tr.check("uav-1", fix(1, 32.1, 301.0), LIM) is None


def test_a_seq_restart_without_silence_is_quarantined() -> None:
    tr = PlausibilityTracker()
    for k in range(300):
        tr.check("uav-1", fix(k, 0.1 * k), LIM)
    assert tr.check("uav-1", fix(0, 29.95), LIM) == "seq_back"  # 0.05 s after the last: not a restart
    assert tr.restarts == 0


def test_a_new_track_is_adopted_after_restart_run_consistent_states_once_the_old_one_is_silent() -> None:
    tr = PlausibilityTracker()
    assert tr.check("uav-1", fix(0, 1.0), LIM) is None
    # the UAV reappears 1000 m away with a moved clock (e.g. a restarted agent placed elsewhere)
    out = [tr.check("uav-1", fix(1 + k, 100.0 + 0.1 * k, 1300.0 + 2.0 * k, stamp_s=1.0 + 0.1 * k,
                                   received_s=2.0 + 0.1 * k), LIM) for k in range(LIM.restart_run)]  # fmt: skip
    assert out[:-1] == ["time_jump"] * (LIM.restart_run - 1) and out[-1] is None
    assert tr.restarts == 1
    assert tr.check("uav-1", fix(LIM.restart_run + 1, 100.0 + 0.1 * LIM.restart_run, 1300.0 + 2.0 * LIM.restart_run,
                                 stamp_s=1.0 + 0.1 * LIM.restart_run,
                                 received_s=2.0 + 0.1 * LIM.restart_run), LIM) is None  # fmt: skip


def test_limits_are_checked() -> None:
    with pytest.raises(ValueError, match="speed_max_mps"):
        PlausibilityLimits(speed_max_mps=0.0, turn_rate_max_radps=0.3)
    with pytest.raises(ValueError, match="time_scale"):
        PlausibilityLimits(speed_max_mps=30.0, turn_rate_max_radps=0.3, time_scale=0.0)
    with pytest.raises(ValueError, match="restart_run"):
        PlausibilityLimits(speed_max_mps=30.0, turn_rate_max_radps=0.3, restart_run=0)
    assert FLEET_LIMITS.speed_max_mps > 100.0 and FLEET_LIMITS.time_scale is None


def test_fix_of_reads_a_wire_state() -> None:
    st = UavState(
        uav_id="uav-1", seq=7, t_s=1.5, stamp_ns=STAMP0, x_m=1.0, y_m=2.0, z_m=120.0, heading_rad=0.5,
        airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=20.0, vy_mps=0.0, mode="tracking", mission_id="m1",
    )  # fmt: skip
    assert fix_of(st, 3.0) == Fix(7, 1.5, STAMP0, 1.0, 2.0, 0.5, "m1", "tracking", 3.0)


def test_a_catch_up_burst_seen_in_part_is_not_a_time_jump_but_running_ahead_of_the_clock_is() -> None:
    """At 20x a host that fell 1 s behind publishes its missed states under one stamp; a receiver whose
    queue dropped most of them sees t_s leap 5 mission s between two states of that stamp. The pair alone
    looks like a time jump; the track knows the sender was on time before, so the leap is only catching
    up. A state ahead of the sender's clock (its t_s beyond where its stamps put it) stays a time jump."""
    lim20 = limits_for(airspeed_max_mps=30.0, turn_rate_max_radps=0.3, time_scale=20.0)
    tr = PlausibilityTracker()
    # on time: a state every 0.1 mission s = 5 ms of stamps, flying 20 m/s east (0.1 m per state)
    for k in range(200):
        t = 0.1 * k
        assert tr.check("uav-1", fix(k, t, 300.0 + 2.0 * t, stamp_s=t / 20.0, received_s=t / 20.0), lim20) is None
    # the host stalls 1 s of wall (20 mission s); then states k = 200..399 all stamped at its wake-up
    wake = 1.995
    seen = [200, 250, 300, 350, 399]  # what the receiver's queue kept
    burst = [fix(k, 0.1 * k, 300.0 + 0.2 * k, stamp_s=wake, received_s=wake + 0.01) for k in seen]
    assert judge(burst[1], burst[2], lim20) == "time_jump"  # a pair of them alone: t_s +5 s under one stamp
    assert [tr.check("uav-1", f, lim20) for f in burst] == [None] * len(seen)
    # a liar on the same key: the next seq, stamped at once, but its clock 30 mission s ahead of the sender's
    liar = fix(400, 0.1 * 399 + 30.0, 300.0 + 0.2 * 399, stamp_s=wake, received_s=wake + 0.02)
    assert tr.check("uav-1", liar, lim20) == "time_jump"
    assert tr.quarantined == {"time_jump": 1}
