"""The judge as written for speed (protocol.plausible._judge) against the module docstring's rules
read literally (the reference below, the judge as first written), and the tracker's fast path on wire
states against its path on :class:`Fix` copies: the same verdict for every generated pair (issue 15)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.clock import TIME_SCALE_MAX
from protocol.messages import UavState
from protocol.plausible import Fix, ImplausibleKind, PlausibilityLimits, PlausibilityTracker, fix_of, judge

STAMP0 = 1_700_000_000_000_000_000


def reference(prev: Fix, new: Fix, lim: PlausibilityLimits) -> ImplausibleKind | None:
    """The rules of protocol.plausible's docstring, one by one, in plain arithmetic."""
    if new.seq < prev.seq - lim.seq_window:
        return "seq_back"
    newer = new.seq > prev.seq
    d_recv = new.received_s - prev.received_s
    d_stamp = (new.stamp_ns - prev.stamp_ns) * 1e-9
    if d_stamp > max(d_recv, 0.0) + lim.stamp_jump_s or (newer and d_stamp < -lim.stamp_jump_s):
        return "time_jump"
    scale = lim.time_scale if lim.time_scale is not None else TIME_SCALE_MAX
    same_clock = new.mission_id == prev.mission_id and new.mode == prev.mode
    if same_clock:
        dt = new.t_s - prev.t_s
        if (newer and dt < -lim.time_jump_s) or dt > scale * max(d_stamp, 0.0) + lim.time_jump_s:
            return "time_jump"
        dt_abs = abs(dt)
    else:
        dt_abs = scale * max(abs(d_recv), abs(d_stamp))
    if math.hypot(new.x_m - prev.x_m, new.y_m - prev.y_m) > lim.margin * lim.speed_max_mps * dt_abs + lim.slack_m:
        return "speed"
    if same_clock and math.isfinite(new.heading_rad) and math.isfinite(prev.heading_rad):
        allowed = lim.margin * lim.turn_rate_max_radps * dt_abs + lim.turn_slack_rad
        wrapped = (new.heading_rad - prev.heading_rad + math.pi) % (2.0 * math.pi) - math.pi
        if allowed < math.pi and abs(wrapped) > allowed:
            return "turn"
    return None


LIMITS = st.builds(
    PlausibilityLimits,
    speed_max_mps=st.floats(1.0, 200.0),
    turn_rate_max_radps=st.floats(0.05, 3.0),
    time_scale=st.none() | st.floats(0.1, 50.0),
)


@st.composite
def pairs(draw: st.DrawFn) -> tuple[Fix, Fix]:
    """A baseline and a next state, mostly near the rules' boundaries (small steps, a few jumps)."""
    seq = draw(st.integers(0, 10_000))
    t = draw(st.floats(0.0, 1000.0))
    x, y, h = draw(st.floats(-5000, 5000)), draw(st.floats(-5000, 5000)), draw(st.floats(-4.0, 4.0))
    h_prev = draw(st.sampled_from([h, h, h, math.nan, math.inf]))
    recv = draw(st.floats(0.0, 1000.0))
    prev = Fix(seq, t, STAMP0 + round(t * 1e9), x, y, h_prev, "m1", "tracking", recv)
    dt = draw(st.floats(-3.0, 10.0))
    step = draw(st.floats(0.0, 400.0))
    angle = draw(st.floats(-math.pi, math.pi))
    new = Fix(
        seq + draw(st.integers(-150, 3)),
        t + dt,
        prev.stamp_ns + round(draw(st.floats(-8.0, 10.0)) * 1e9),
        x + step * math.cos(angle),
        y + step * math.sin(angle),
        draw(st.sampled_from([math.nan, -math.inf, h + draw(st.floats(-3.5, 3.5))])),
        draw(st.sampled_from(["m1", "m1", "m2", None])),
        draw(st.sampled_from(["tracking", "tracking", "hold"])),
        recv + draw(st.floats(-1.0, 10.0)),
    )
    return prev, new


@settings(max_examples=600, deadline=None)
@given(pairs(), LIMITS)
def test_the_fast_judge_gives_the_reference_verdict(pair: tuple[Fix, Fix], lim: PlausibilityLimits) -> None:
    prev, new = pair
    assert judge(prev, new, lim) == reference(prev, new, lim)


def wire(f: Fix, uav_id: str = "uav-1") -> UavState:
    return UavState(
        uav_id=uav_id, seq=f.seq, t_s=f.t_s, stamp_ns=f.stamp_ns, x_m=f.x_m, y_m=f.y_m, z_m=100.0,
        heading_rad=f.heading_rad, airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=0.0, vy_mps=0.0, mode=f.mode,
        mission_id=f.mission_id,
    )  # fmt: skip


@settings(max_examples=80, deadline=None)
@given(st.lists(pairs(), min_size=2, max_size=30), LIMITS)
def test_the_tracker_on_wire_states_follows_its_path_on_fixes(
    chain: list[tuple[Fix, Fix]], lim: PlausibilityLimits
) -> None:
    on_fixes, on_states = PlausibilityTracker(), PlausibilityTracker()
    for prev, new in chain:  # each pair's states in turn: baselines, candidates, restarts and adoptions mix
        for f in (prev, new):
            st_ = wire(f)
            assert fix_of(st_, f.received_s) == f
            assert on_fixes.check("uav-1", f, lim) == on_states.check_state("uav-1", st_, f.received_s, lim)
    assert on_fixes.quarantined == on_states.quarantined and on_fixes.restarts == on_states.restarts


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(pairs(), st.sampled_from(["uav-1", "uav-2", "uav-3"])), min_size=2, max_size=30), LIMITS)
def test_a_batch_judged_at_once_gets_the_verdicts_of_one_state_at_a_time(
    chain: list[tuple[tuple[Fix, Fix], str]], lim: PlausibilityLimits
) -> None:
    one, many = PlausibilityTracker(), PlausibilityTracker()
    by_mission = {"m2": PlausibilityLimits(speed_max_mps=10.0, turn_rate_max_radps=0.1)}
    for (prev, new), uav in chain:
        for f in (prev, new):
            batch = [wire(f, uav), wire(f._replace(seq=f.seq + 1), uav)]  # two of one UAV in one batch
            want = [
                (i, k)
                for i, s in enumerate(batch)
                if (k := one.check_state(uav, s, f.received_s, by_mission.get(s.mission_id, lim))) is not None
            ]
            assert many.check_many(batch, f.received_s, by_mission, lim) == want
    assert one.quarantined == many.quarantined and one.restarts == many.restarts


@settings(max_examples=1500, deadline=None)
@given(pairs(), LIMITS, st.floats(-20.0, 20.0), st.integers(0, 3))
def test_a_state_judged_in_a_batch_gets_the_verdict_and_leaves_the_track_of_one_judged_alone(
    pair: tuple[Fix, Fix], lim: PlausibilityLimits, lead_shift_s: float, usual: int
) -> None:
    """The batch path judges the usual case inline: at the rules' boundaries (the pairs above) it must
    agree with :meth:`check_state` on the verdict and on the track it leaves (baseline, lead). Most
    cases (``usual`` > 0) are that case's shape: a newer state on the same clock."""
    prev, new = pair
    if usual:
        new = new._replace(seq=prev.seq + usual, mission_id=prev.mission_id, mode=prev.mode)
    # an earlier accepted state whose lead on the clock differs (a catch-up seen before, or not)
    early = prev._replace(seq=prev.seq - 1, t_s=prev.t_s - 0.1 + lead_shift_s * 0.01, received_s=prev.received_s - 0.1)
    states = [wire(f) for f in (early, prev, new)]
    one, many = PlausibilityTracker(), PlausibilityTracker()
    for t in (one, many):
        t.check_state("uav-1", states[0], early.received_s, lim)
        t.check_state("uav-1", states[1], prev.received_s, lim)
    want = one.check_state("uav-1", states[2], new.received_s, lim)
    got = many.check_many([states[2]], new.received_s, {}, lim)
    assert got == ([] if want is None else [(0, want)])
    a, b = one._tracks["uav-1"], many._tracks["uav-1"]
    assert a.accepted is b.accepted and a.accepted_s == b.accepted_s and a.candidate is b.candidate
    assert (a.lead_max, a.lead_scale, a.run) == (b.lead_max, b.lead_scale, b.run)
    assert one.quarantined == many.quarantined and one.restarts == many.restarts


@pytest.mark.parametrize("turn_rad", [0.5, 2.5, 3.1])
def test_a_turn_bound_between_half_pi_and_pi_is_still_judged_in_a_batch(turn_rad: float) -> None:
    """The allowed turn here is 1.5 x 3 rad/s x 0.4 s + 0.05 = 1.85 rad (in [pi/2, pi)): a heading that
    turned by more is rejected on the batch path as alone; one that turned by less is accepted."""
    lim = PlausibilityLimits(speed_max_mps=200.0, turn_rate_max_radps=3.0)
    prev = Fix(10, 5.0, STAMP0 + 5_000_000_000, 0.0, 0.0, 0.2, "m1", "tracking", 100.0)
    new = Fix(11, 5.4, STAMP0 + 5_400_000_000, 10.0, 0.0, 0.2 + turn_rad, "m1", "tracking", 100.4)
    one, many = PlausibilityTracker(), PlausibilityTracker()
    states = [wire(prev), wire(new)]
    for t in (one, many):
        t.check_state("uav-1", states[0], prev.received_s, lim)
    want = one.check_state("uav-1", states[1], new.received_s, lim)
    assert want == (None if turn_rad < 1.85 else "turn") == reference(prev, new, lim)
    assert many.check_many([states[1]], new.received_s, {}, lim) == ([] if want is None else [(0, want)])
