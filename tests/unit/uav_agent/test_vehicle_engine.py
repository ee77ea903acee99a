"""uav_agent logic without I/O: the mode machine and the engine's stepping."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable

import numpy as np
import pytest

from protocol import Command
from protocol.control import control_params
from protocol.presets import load_preset
from uav_agent.engine import EngineConfig, EngineStats, advance
from uav_agent.swarm import plan_assignments
from uav_agent.vehicle import Sample, Vehicle

CFG = EngineConfig()


def _cmd(op: str, cid: str = "c", **kw: object) -> Command:
    return Command(op=op, command_id=cid, stamp_ns=time.time_ns(), t_s=0.0, **kw)  # type: ignore[arg-type]


def _run(vs: list[Vehicle], t_end: float, published: list[tuple[str, float]] | None = None) -> EngineStats:
    stats = EngineStats()
    t0 = vs[0].t0_ns
    scale = vs[0].time_scale
    now = t0
    mono = 0.0
    step_ns = int(CFG.control_dt_s / scale * 1e9)
    while vs[0].t_s < t_end - 1e-9:
        now += step_ns
        mono += step_ns * 1e-9
        advance(
            vs, now, mono, CFG, stats, lambda v: published.append((v.uav_id, v.t_s)) if published is not None else None
        )
    return stats


def test_idle_loiter_is_a_minimum_radius_circle() -> None:
    v = Vehicle("u", 100.0, 0.0, 0.0, cruise_mps=20.0, turn_rate_max_radps=0.25)
    v.t0_ns, v.time_scale = 0, 1.0
    xs = []
    period = 2 * math.pi / 0.25
    pub: list[tuple[str, float]] = []
    while v.t_s < period - 1e-9:
        _run([v], v.t_s + 0.05, pub)
        xs.append((v.x_m, v.y_m))
    pts = np.array(xs)
    centre = np.array([100.0, 20.0 / 0.25])
    assert np.allclose(np.hypot(*(pts - centre).T), 20.0 / 0.25, atol=1e-9)  # radius u1/omega_max
    wt = 0.25 * v.t_s  # exact arc: angle swept = omega t
    assert (v.x_m, v.y_m) == pytest.approx((100.0 + 80.0 * math.sin(wt), 80.0 - 80.0 * math.cos(wt)), abs=1e-6)
    ts = [t for _, t in pub]
    assert np.allclose(np.diff(ts), 0.1)  # 10 Hz on the mission-time grid


def test_return_flies_onto_the_home_circle() -> None:
    v = Vehicle("u", 0.0, 0.0, 0.0)
    v.mode = "return"
    v.x_m, v.y_m = 2500.0, -1500.0
    v.t0_ns, v.time_scale = 0, 1.0
    _run([v], 600.0)
    assert math.hypot(v.x_m, v.y_m) == pytest.approx(v.home_radius_m, abs=1.0)


def test_mode_machine() -> None:
    spec = load_preset("paper-4uav-chain")
    v = Vehicle("uav-1", 500.0, 500.0, 0.0, parked=True)
    assert v.handle(_cmd("start"), 0, dt_s=0.05) == (False, "cannot start from mode 'idle': no mission assigned")
    cmds = dict(plan_assignments(spec, mission_id="m1", t0_ns=0, time_scale=2.0, target_id="t"))
    assert cmds["uav-1"].neighbour_ids == ("uav-2",)
    assert cmds["uav-4"].neighbour_ids == ()
    assert v.handle(cmds["uav-1"], 0, dt_s=0.05) == (True, "")
    assert v.mode == "assigned" and v.time_scale == 2.0
    assert v.handle(_cmd("start"), 0, dt_s=0.05) == (True, "") and v.mode == "tracking"
    ok, why = v.handle(
        plan_assignments(spec, mission_id="m2", t0_ns=0, time_scale=2.0, target_id="t")[0][1], 0, dt_s=0.05
    )
    assert not ok and why == "busy: tracking mission 'm1'; release it first"
    assert v.handle(_cmd("hold"), 0, dt_s=0.05) == (True, "") and v.mode == "hold"
    assert v.handle(_cmd("hold"), 0, dt_s=0.05) == (False, "hold needs mode 'tracking', not 'hold'")
    assert v.handle(_cmd("resume"), 0, dt_s=0.05) == (True, "") and v.mode == "tracking"
    assert v.handle(_cmd("abort"), 0, dt_s=0.05) == (True, "")
    assert v.mode == "idle" and v.mission is None  # parked vehicle never flew
    assert v.handle(_cmd("abort"), 0, dt_s=0.05) == (False, "no mission to abort")


def test_ring_assignment_needs_both_neighbours() -> None:
    spec = load_preset("paper-4uav-ring")
    cmds = dict(plan_assignments(spec, mission_id="m", t0_ns=0, time_scale=1.0, target_id="t"))
    # CCW ring 1, 3, 2, 4: [previous, next] and the continuous gaps of the initial bearings
    assert cmds["uav-1"].neighbour_ids == ("uav-4", "uav-3")
    assert cmds["uav-1"].gap_next_rad == pytest.approx(math.pi / 2)
    gaps = [cmds[u].gap_next_rad for u in ("uav-1", "uav-3", "uav-2", "uav-4")]
    assert sum(gaps) == pytest.approx(2 * math.pi)  # type: ignore[arg-type]
    v = Vehicle("uav-1", 500.0, 500.0, 0.0)
    bad = Command(
        op="assign",
        command_id="x",
        stamp_ns=0,
        t_s=0.0,
        mission_id="m",
        slot=0,
        neighbour_ids=("uav-3",),
        spacing_rad=math.pi / 2,
        control=control_params(spec),
        t0_ns=0,
        time_scale=1.0,
        target_id="t",
    )
    assert v.handle(bad, 0, dt_s=0.05) == (False, "ring with 4 UAVs needs 2 neighbour ids, got 1")


def test_stale_neighbour_drops_spacing_and_reports_degraded() -> None:
    spec = load_preset("paper-4uav-chain")
    cmds = dict(plan_assignments(spec, mission_id="m", t0_ns=0, time_scale=1.0, target_id="t"))
    v = Vehicle("uav-1", 500.0, 500.0, 0.0, parked=True)
    v.handle(cmds["uav-1"], 0, dt_s=0.05)
    v.handle(_cmd("start"), 0, dt_s=0.05)
    v.neighbours["uav-2"] = Sample(-800.0, -600.0, 0.0, 20.0, 0.0, 0, received_mono_s=0.0)
    stats = EngineStats()
    advance([v], int(0.05e9), 0.5, CFG, stats, lambda _: None)  # sample 0.5 s old: fresh
    assert not v.degraded and v.airspeed_mps != pytest.approx(20.0)
    advance([v], int(0.10e9), 1.6, CFG, stats, lambda _: None)  # 1.6 s > 1 s: stale
    assert v.degraded and v.airspeed_mps == pytest.approx(20.0)  # nominal speed, spacing term dropped


def test_catch_up_counts_missed_ticks_and_publishes_on_the_grid() -> None:
    v = Vehicle("u", 0.0, 0.0, 0.0)
    v.t0_ns, v.time_scale = 0, 1.0
    stats = EngineStats()
    pub: list[float] = []
    advance([v], int(1.0e9), 0.0, CFG, stats, lambda vv: pub.append(vv.t_s))
    assert stats.ticks == 20 and stats.missed_ticks == 19
    assert pub == pytest.approx([0.1 * k for k in range(11)])  # t = 0 and every 0.1 s, none off the grid


def _started_fleet(t0_ns: int) -> list[Vehicle]:
    """paper-4uav-ring assigned and started on a clock whose mission time 0 is at wall t0_ns."""
    spec = load_preset("paper-4uav-ring")
    vs = []
    for uid, cmd in plan_assignments(spec, mission_id="m", t0_ns=t0_ns, time_scale=1.0, target_id="t"):
        u = next(u for u in spec.uavs if u.id == uid)
        v = Vehicle(uid, u.position_m[0] + 50.0, u.position_m[1], 0.3)  # flying, not parked at its start point
        assert v.handle(cmd, 0, dt_s=CFG.control_dt_s) == (True, "")
        assert v.handle(_cmd("start", "s"), 0, dt_s=CFG.control_dt_s) == (True, "")
        vs.append(v)
    return vs


def test_catching_up_in_one_call_equals_ticking_on_time_across_mission_time_zero() -> None:
    """Mission time 0 is 0.5 s after the start: the vehicles loiter until then, then track. One call
    that catches up 0.8 s at a time gives the states, ticks and publishes of 50 ms calls, exactly."""
    on_time, late = _started_fleet(int(0.5e9)), _started_fleet(int(0.5e9))
    assert all(v.mode == "tracking" and not v.parked and v.t_s < 0.0 for v in on_time)
    pubs: dict[str, list[tuple[str, float, float, float]]] = {"on_time": [], "late": []}
    stats = {"on_time": EngineStats(), "late": EngineStats()}

    def record(name: str) -> Callable[[Vehicle], None]:
        return lambda v: pubs[name].append((v.uav_id, v.t_s, v.x_m, v.heading_rad))

    for k in range(1, 81):  # 4 s
        advance(on_time, int(k * 0.05e9), k * 0.05, CFG, stats["on_time"], record("on_time"))
        if k % 16 == 0:
            advance(late, int(k * 0.05e9), k * 0.05, CFG, stats["late"], record("late"))
    for a, b in zip(on_time, late, strict=True):
        assert (a.t_s, a.x_m, a.y_m, a.heading_rad, a.airspeed_mps) == (
            b.t_s,
            b.x_m,
            b.y_m,
            b.heading_rad,
            b.airspeed_mps,
        )
        assert a.t_s == pytest.approx(3.5)
    assert sorted(pubs["on_time"]) == sorted(pubs["late"]) and len(pubs["late"]) == 4 * 41  # t = -0.5, -0.4, ..., 3.5
    assert stats["on_time"].ticks == stats["late"].ticks == 4 * 80
    assert stats["on_time"].missed_ticks == 0 and stats["late"].missed_ticks == 4 * 15 * 5
    # before mission time 0: the idle loiter (turn-rate limit), after it the guidance law's command
    early = [p for p in pubs["on_time"] if p[1] < 0.0]
    assert len(early) == 4 * 5 and {round(p[1], 9) for p in early} == {-0.5, -0.4, -0.3, -0.2, -0.1}
    w_max = on_time[0].turn_rate_max_radps
    for uid in ("uav-1", "uav-2", "uav-3", "uav-4"):
        heading = [p[3] for p in pubs["on_time"] if p[0] == uid]
        turns = [b - a for a, b in itertools.pairwise(heading)]
        assert turns[:5] == pytest.approx([w_max * 0.1] * 5)  # loitering up to t = 0
    assert all(v.range_m is not None and math.isfinite(v.range_m) for v in late)  # then the tracking law


def test_engine_config_validation() -> None:
    with pytest.raises(ValueError, match="control_dt_s"):
        EngineConfig(control_dt_s=float("nan"))


def test_ring_gaps_from_the_assignment_survive_late_neighbours() -> None:
    """Re-planned ring: a gap of 181 deg given in the assign must not be re-read as -179 deg when the
    new neighbour is heard only a few ticks after the assign (regression)."""
    from protocol.mission import MissionSpec

    spec = MissionSpec.model_validate(
        {
            "architecture": "ring",
            "ordering": "as_listed",
            "uavs": [
                {"id": "a", "position_m": [300.0, 0.0], "heading_rad": 1.5708},
                {"id": "b", "position_m": [300.0 * math.cos(2.0), 300.0 * math.sin(2.0)], "heading_rad": 3.5708},
                {"id": "c", "position_m": [300.0 * math.cos(-3.16), 300.0 * math.sin(-3.16)], "heading_rad": -1.59},
            ],
        }
    )
    cmds = dict(plan_assignments(spec, mission_id="m", t0_ns=0, time_scale=1.0, target_id="t"))
    cmd = cmds["a"]
    assert cmd.neighbour_ids == ("c", "b")
    assert cmd.gap_prev_rad is not None and math.degrees(cmd.gap_prev_rad) == pytest.approx(181.05, abs=0.1)
    v = Vehicle("a", 300.0, 0.0, 1.5708, parked=True)
    v.handle(cmd, 0, dt_s=0.05)
    v.handle(_cmd("start"), 0, dt_s=0.05)
    stats = EngineStats()
    advance([v], int(0.10e9), 0.1, CFG, stats, lambda _: None)  # two ticks without neighbour samples
    assert v.degraded and math.isnan(v.gap_prev_rad)
    for nb in ("b", "c"):
        u = spec.uavs[[x.id for x in spec.uavs].index(nb)]
        v.neighbours[nb] = Sample(u.position_m[0], u.position_m[1], 0.0, 0.0, 0.1, 0, received_mono_s=0.1)
    advance([v], int(0.15e9), 0.15, CFG, stats, lambda _: None)
    assert not v.degraded
    assert math.degrees(v.gap_prev_rad) == pytest.approx(181.05, abs=0.5)  # not -178.95
    assert v.gap_prev_rad + v.gap_next_rad + (cmds["b"].gap_next_rad or 0.0) == pytest.approx(2 * math.pi, abs=0.01)


@pytest.mark.parametrize("gain", [None, 2.0])
def test_return_home_flies_the_heading_law_with_the_missions_gain(gain: float | None) -> None:
    """Return home: u2 = sat(-k psi_e + psi_d_dot) (CONTROL_SPEC §6) with k the assigned spec's
    heading_gain_per_s (the MissionSpec default 0.5 before any assignment)."""
    from protocol.mission import MissionSpec
    from sim_core.guidance import desired_heading, desired_heading_rate

    v = Vehicle("uav-1", 0.0, 0.0, 0.0)
    k = 0.5
    if gain is not None:
        spec = MissionSpec.model_validate({**load_preset("paper-4uav-chain").model_dump(), "heading_gain_per_s": gain})
        cmds = dict(plan_assignments(spec, mission_id="m", t0_ns=0, time_scale=1.0, target_id="t"))
        assert v.handle(cmds["uav-1"], 0, dt_s=0.05) == (True, "")
        k = gain
    assert v.heading_gain_per_s == k
    assert v.handle(_cmd("return"), 0, dt_s=0.05) == (True, "")
    v.x_m, v.y_m = 2500.0, -1500.0
    psi_d = float(desired_heading(v.x_m, v.y_m, radius_m=v.home_radius_m))
    v.heading_rad = psi_d + 0.05
    u1 = v.cruise_mps
    rate = float(
        desired_heading_rate(
            v.x_m, v.y_m, u1 * math.cos(v.heading_rad), u1 * math.sin(v.heading_rad), radius_m=v.home_radius_m
        )
    )
    advance([v], int(0.05e9), 0.0, CFG, EngineStats(), lambda _: None)
    assert abs(-k * 0.05 + rate) < v.turn_rate_max_radps  # unsaturated: the gain shows
    assert v.turn_rate_radps == pytest.approx(-k * 0.05 + rate, abs=1e-12)


def test_neighbours_are_judged_on_the_clock_the_start_set() -> None:
    """The assignment's limits follow a start that changes the time scale: judged at the assignment's
    2x, a neighbour's 4 mission s in 0.1 s of stamps would be a time jump at the started 50x it is not
    (found under load, where a catching-up host publishes such steps: 197-252 false time jumps in the
    spoof test)."""
    from protocol.plausible import Fix, judge

    spec = load_preset("paper-4uav-ring")
    v = Vehicle("uav-1", 500.0, 500.0, 0.0, parked=True)
    cmds = dict(plan_assignments(spec, mission_id="m1", t0_ns=0, time_scale=2.0, target_id="t"))
    assert v.handle(cmds["uav-1"], 0, dt_s=0.05) == (True, "")
    assert v.mission is not None
    before = v.mission.plausibility
    assert before.time_scale == 2.0 and v.mission.plausibility is before  # kept while the clock stays
    prev = Fix(10, 100.0, 10**18, 500.0, 0.0, 0.0, "m1", "tracking", 5.0)
    new = Fix(11, 104.0, 10**18 + 100_000_000, 501.0, 0.0, 0.0, "m1", "tracking", 5.1)
    assert judge(prev, new, before) == "time_jump"
    assert v.handle(_cmd("start", time_scale=50.0), 0, dt_s=0.05) == (True, "")
    after = v.mission.plausibility
    assert after.time_scale == 50.0 and judge(prev, new, after) is None


def _mixed_host(phase_ns: int) -> list[Vehicle]:
    """Two paper rings on clocks ``phase_ns`` apart (their ticks in phases of their own), a parked idle
    vehicle and a loitering one: what one host flies."""
    spec = load_preset("paper-4uav-ring")
    vs = []
    for k, t0_ns in enumerate((int(0.3e9), int(0.3e9) + phase_ns)):
        for uid, cmd in plan_assignments(spec, mission_id=f"m{k}", t0_ns=t0_ns, time_scale=2.0, target_id="t"):
            u = next(u for u in spec.uavs if u.id == uid)
            v = Vehicle(f"{uid}-{k}", u.position_m[0] + 50.0, u.position_m[1], 0.3)
            cmd = Command(**{**{f: getattr(cmd, f) for f in cmd.__struct_fields__}, "neighbour_ids": tuple(
                f"{n}-{k}" for n in cmd.neighbour_ids)})  # fmt: skip
            assert v.handle(cmd, 0, dt_s=CFG.control_dt_s) == (True, "")
            assert v.handle(_cmd("start", "s"), 0, dt_s=CFG.control_dt_s) == (True, "")
            vs.append(v)
    parked = Vehicle("parked", 0.0, 0.0, 0.0, parked=True)
    loiter = Vehicle("loiter", 900.0, 0.0, 1.0)
    loiter.t0_ns, loiter.time_scale = int(0.01e9), 1.0
    return [*vs, parked, loiter]


def test_vehicles_with_nothing_due_are_skipped_without_changing_anything() -> None:
    """The quiet skip (advance's docstring) against the same host stepped with it defeated (every
    vehicle looked at in every call): identical states, publishes and counters, on irregular calls."""
    skipping, looking = _mixed_host(int(0.021e9)), _mixed_host(int(0.021e9))
    pubs: dict[str, list[tuple[str, float, float, float, int]]] = {"skip": [], "look": []}
    stats = {"skip": EngineStats(), "look": EngineStats()}
    rng = np.random.default_rng(7)
    now_ns, woken = 0, []
    for _ in range(400):
        now_ns += int(rng.integers(1, 40)) * 1_000_000  # calls 1-39 ms apart, off every grid
        for v in looking:
            v.quiet_until_ns = 0
        for name, vs in (("skip", skipping), ("look", looking)):
            before = [v.quiet_until_ns for v in vs]
            due = advance(
                vs, now_ns, now_ns * 1e-9, CFG, stats[name],
                lambda v, n=name: pubs[n].append((v.uav_id, v.t_s, v.x_m, v.heading_rad, v.seq)),
            )  # fmt: skip
            assert due == min(v.quiet_until_ns for v in vs) and due > now_ns
            if name == "skip":
                woken.append(sum(now_ns >= q for q in before))
    for a, b in zip(skipping, looking, strict=True):
        assert (a.t_s, a.x_m, a.y_m, a.heading_rad, a.airspeed_mps, a.mode) == (
            b.t_s, b.x_m, b.y_m, b.heading_rad, b.airspeed_mps, b.mode,
        )  # fmt: skip
    assert pubs["skip"] == pubs["look"] and len(pubs["skip"]) > 400
    assert stats["skip"] == stats["look"]
    assert min(woken) < len(skipping)  # some calls did skip vehicles (else this proves nothing)


def test_a_command_ends_the_quiet_and_the_due_time_is_the_next_tick() -> None:
    v = Vehicle("u", 0.0, 0.0, 0.0)
    v.t0_ns, v.time_scale = 0, 2.0
    stats = EngineStats()
    due = advance([v], int(0.1e9), 0.1, CFG, stats, lambda _: None)
    # mission time 0.2 s after 0.1 s of wall time at scale 2; the next tick at 0.25 s is wall 125 ms
    assert v.t_s == pytest.approx(0.2) and due == v.quiet_until_ns == int(0.125e9) - 1000
    assert advance([v], int(0.12e9), 0.12, CFG, stats, lambda _: None) == due and v.t_s == pytest.approx(0.2)
    assert v.handle(_cmd("return", "r"), int(0.12e9), dt_s=CFG.control_dt_s) == (True, "")
    assert v.quiet_until_ns == 0  # looked at again in the very next call


def test_the_host_sleeps_until_just_after_the_earliest_due_time() -> None:
    from uav_agent.engine import QUIET_EARLY_NS
    from uav_agent.host import WAKE_MARGIN_S, _sleep_s

    now = 10**18
    due = now + 20_000_000 - QUIET_EARLY_NS  # what advance returns for a tick due in 20 ms
    assert _sleep_s(due, now) == pytest.approx(0.020 + WAKE_MARGIN_S)
    assert _sleep_s(now - 10 * QUIET_EARLY_NS, now) == 0.0  # overdue: at once
    assert _sleep_s(now + 3600 * 10**9, now) == 0.05  # nothing due: look again (commands) in 50 ms
