"""The compiled usual case of the plausibility judge (protocol/_judge.c) against the Python path it
replaces: on random streams of several UAVs in batches, both take and reject the same states and leave
the same tracks (baseline object, receipt time, lead, candidate), the counters equal (issue 15)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import plausible
from protocol.messages import UavState
from protocol.plausible import FLEET_LIMITS, Fix, PlausibilityLimits, PlausibilityTracker

STAMP0 = 1_700_000_000_000_000_000


pytestmark = pytest.mark.skipif(
    not plausible.JUDGE_COMPILED and os.environ.get("SKYRING_REQUIRE_COMPILED") != "1",
    reason="protocol/_judge.c was not built (no C compiler?): `pip install -e .` builds it; "
    "SKYRING_REQUIRE_COMPILED=1 (as in CI) makes these fail instead",
)


def test_the_compiled_judge_is_built() -> None:
    """setup.py builds it wherever a C compiler is (make install, the image's wheel stage): without it the
    gate costs 7-20x as much per state (docs/plausibility.md "Cost"). Rebuild: pip install -e ."""
    assert plausible.JUDGE_COMPILED, "protocol/_judge.c was not built: run `pip install -e .` with a C compiler"


@pytest.fixture
def python_path(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """check_many on its Python path (as where the extension was not built)."""
    monkeypatch.setattr(plausible, "_usual", None)
    yield


def state(uav: str, seq: int, t_s: float, stamp_ns: int, x: float, y: float, h: float, mission: str | None,
          mode: str = "tracking") -> UavState:  # fmt: skip
    return UavState(uav_id=uav, seq=seq, t_s=t_s, stamp_ns=stamp_ns, x_m=x, y_m=y, z_m=100.0, heading_rad=h,
                    airspeed_mps=20.0, turn_rate_radps=0.0, vx_mps=0.0, vy_mps=0.0, mode=mode, mission_id=mission)  # type: ignore[arg-type]  # fmt: skip


@st.composite
def streams(draw: st.DrawFn) -> list[tuple[float, list[UavState], int]]:
    """Batches (receipt time, states, whether m1's limits are :data:`RESCALED`) of 1-4 UAVs flying on at
    ~10 Hz, with what the usual case must hand over mixed in: jumps in space, time and seq, duplicates, a
    changed mission or mode, NaN or infinite headings, ints where floats belong, seqs near int64's end,
    and restarts."""
    uavs = [f"uav-{i}" for i in range(draw(st.integers(1, 4)))]
    pos = {u: [draw(st.floats(-2000, 2000)), draw(st.floats(-2000, 2000)), draw(st.floats(-3, 3))] for u in uavs}
    seq = dict.fromkeys(uavs, draw(st.sampled_from([0, 5, 2**62])))
    t_s, recv = draw(st.floats(0.0, 500.0)), 100.0
    stamp = STAMP0
    out: list[tuple[float, list[UavState], int]] = []
    for _ in range(draw(st.integers(1, 25))):
        step_s = draw(st.sampled_from([0.1, 0.1, 0.1, 0.0, 0.05, 0.3, 1.5, 7.0]))
        t_s += step_s * draw(st.sampled_from([1.0, 1.0, 1.0, 2.0, 0.5, -1.0]))
        stamp += round(step_s * 1e9) + draw(st.sampled_from([0, 0, 0, 1, -1, 3_000_000_000, -6_000_000_000]))
        recv += step_s + draw(st.sampled_from([0.0, 0.0, 0.01, 2.0, -0.5]))
        batch: list[UavState] = []
        for _ in range(draw(st.integers(0, 6))):
            u = draw(st.sampled_from(uavs))
            p = pos[u]
            # m1's reach is 1.5 x 25 m/s (+ 5 m): speeds around it test the boundary
            speed = draw(st.sampled_from([20.0, 20.0, 0.0, 400.0, 5000.0]) | st.floats(30.0, 60.0))
            ang = draw(st.floats(-math.pi, math.pi))
            p[0] += speed * step_s * math.cos(ang)
            p[1] += speed * step_s * math.sin(ang)
            p[2] += draw(st.sampled_from([0.0, 0.0, 0.02, -0.05, 1.0, 3.0, math.nan, math.inf]))
            seq[u] += draw(st.sampled_from([1, 1, 1, 1, 0, 2, -1, -150, -seq[u]]))
            seq[u] = min(max(seq[u], 0), 2**63 - 1)
            x: float = p[0]
            if draw(st.integers(0, 20)) == 0:
                x = int(x)  # an int where a float belongs (a struct built in Python: no validation)
            mission = draw(st.sampled_from(["m1", "m1", "m1", "m2", None]))
            mode = draw(st.sampled_from(["tracking", "tracking", "tracking", "hold"]))
            batch.append(state(u, seq[u], t_s, max(stamp, 0), x, p[1], p[2], mission, mode))
        out.append((recv, batch, draw(st.sampled_from([0, 0, 0, 1]))))
    return out


LIMITS: dict[str | None, PlausibilityLimits] = {
    "m1": PlausibilityLimits(speed_max_mps=25.0, turn_rate_max_radps=0.5, time_scale=1.0),
    "m2": PlausibilityLimits(speed_max_mps=40.0, turn_rate_max_radps=1.0, time_scale=4.0),
}
RESCALED: dict[str | None, PlausibilityLimits] = {
    **LIMITS,
    "m1": PlausibilityLimits(speed_max_mps=25.0, turn_rate_max_radps=0.5, time_scale=2.0),
}
"""m1's time scale changed (an operator's ``time_scale``): a track's lead was taken at another scale."""


def tracks_of(t: PlausibilityTracker) -> dict[str, tuple[object, ...]]:
    return {
        u: (tr.accepted, tr.accepted_s, tr.candidate, tr.candidate_s, tr.run, tr.lead_max, tr.lead_scale)
        for u, tr in t._tracks.items()
    }


def same_floats(a: dict[str, tuple[object, ...]], b: dict[str, tuple[object, ...]]) -> bool:
    """Equal, objects by identity and floats bit for bit (NaN equal to NaN)."""
    if a.keys() != b.keys():
        return False
    for u in a:
        for x, y in zip(a[u], b[u], strict=True):
            if isinstance(x, float) and isinstance(y, float):
                if not (x == y or (math.isnan(x) and math.isnan(y))):
                    return False
            elif x is not y and x != y:
                return False
    return True


Stream = list[tuple[float, list[UavState], int]]


def judge_stream(stream: Stream, compiled: bool) -> tuple[list[object], PlausibilityTracker]:
    saved = plausible._usual
    if not compiled:
        plausible._usual = None
    try:
        t = PlausibilityTracker()
        verdicts: list[object] = []
        for recv, batch, rescaled in stream:
            verdicts.append(t.check_many(batch, recv, RESCALED if rescaled else LIMITS, FLEET_LIMITS))
            verdicts.append(tracks_of(t))
        return verdicts, t
    finally:
        plausible._usual = saved


@settings(max_examples=400, deadline=None)
@given(streams())
def test_compiled_and_python_paths_take_the_same_states_and_leave_the_same_tracks(
    stream: list[tuple[float, list[UavState], int]],
) -> None:
    assert plausible.JUDGE_COMPILED
    got, a = judge_stream(stream, compiled=True)
    want, b = judge_stream(stream, compiled=False)
    for g, w in zip(got, want, strict=True):
        if isinstance(g, dict):
            assert isinstance(w, dict) and same_floats(g, w)
        else:
            assert g == w
    assert a.quarantined == b.quarantined and a.restarts == b.restarts


def test_the_usual_case_is_taken_compiled_and_a_liar_is_still_refused() -> None:
    """A hundred UAVs on a 300 m circle, then one state 5 km away among plausible ones: the compiled path
    takes the plausible ones (the tracks follow them) and hands the liar to the whole judge, which
    rejects it as a speed jump; the UAV after it in the batch is taken again."""
    assert plausible.JUDGE_COMPILED
    t = PlausibilityTracker()
    lim: dict[str | None, PlausibilityLimits] = {"m1": LIMITS["m1"]}

    def ring(k: int) -> list[UavState]:
        out = []
        for i in range(100):
            a = 2 * math.pi * i / 100 + 20.0 / 300.0 * 0.1 * k
            out.append(state(f"u{i}", k, 0.1 * k, STAMP0 + k * 100_000_000, 300 * math.cos(a), 300 * math.sin(a),
                             a + math.pi / 2, "m1"))  # fmt: skip
        return out

    assert t.check_many(ring(0), 0.0, lim, FLEET_LIMITS) == []
    batch = ring(1)
    liar = state("u50", 1, 0.1, STAMP0 + 100_000_000, 5000.0, 0.0, 0.0, "m1")
    batch[50] = liar
    assert plausible._usual is not None
    assert plausible._usual(batch, 0, 0.1, t._tracks, lim, FLEET_LIMITS) == 50  # the usual case stops there
    t2 = PlausibilityTracker()
    t2.check_many(ring(0), 0.0, lim, FLEET_LIMITS)
    assert t2.check_many(batch, 0.1, lim, FLEET_LIMITS) == [(50, "speed")]
    assert t2._tracks["u51"].accepted is batch[51] and t2._tracks["u50"].accepted is not liar
    assert t2.quarantined["speed"] == 1


def test_a_fix_baseline_or_a_str_subclass_goes_the_whole_way() -> None:
    """What the compiled path does not read (a Fix baseline, a str subclass as mission id, limits of
    another type) is handed over."""

    class Sneaky(str):
        def __eq__(self, other: object) -> bool:  # Python code the compiled path must never run
            raise AssertionError("compared in C")

        __hash__ = str.__hash__

    t = PlausibilityTracker()
    t.accept("u1", Fix(1, 0.0, STAMP0, 0.0, 0.0, 0.0, "m1", "tracking", 0.0))
    s = state("u1", 2, 0.1, STAMP0 + 100_000_000, 2.0, 0.0, 0.0, "m1")
    assert plausible._usual is not None
    assert plausible._usual([s], 0, 0.1, t._tracks, LIMITS, FLEET_LIMITS) == 0  # handed over
    assert t.check_many([s], 0.1, LIMITS, FLEET_LIMITS) == []  # accepted the whole way
    s2 = state("u1", 3, 0.2, STAMP0 + 200_000_000, 4.0, 0.0, 0.0, Sneaky("m1"))
    assert plausible._usual([s2], 0, 0.2, t._tracks, {}, FLEET_LIMITS) == 0

    class OtherLimits(PlausibilityLimits):  # its attributes could be Python code: not read in C
        pass

    s3 = state("u1", 3, 0.2, STAMP0 + 200_000_000, 4.0, 0.0, 0.0, "m1")
    other = OtherLimits(speed_max_mps=25.0, turn_rate_max_radps=0.5)
    assert plausible._usual([s3], 0, 0.2, t._tracks, {"m1": other}, FLEET_LIMITS) == 0
    assert plausible._usual([s3], 0, 0.2, t._tracks, {"m1": LIMITS["m1"]}, FLEET_LIMITS) == 1  # taken


@pytest.mark.usefixtures("python_path")
def test_without_the_extension_check_many_judges_in_python() -> None:
    t = PlausibilityTracker()
    a = state("u1", 1, 0.0, STAMP0, 0.0, 0.0, 0.0, "m1")
    b = state("u1", 2, 0.1, STAMP0 + 100_000_000, 2.0, 0.0, 0.0, "m1")
    c = state("u1", 3, 0.2, STAMP0 + 200_000_000, 900.0, 0.0, 0.0, "m1")
    assert t.check_many([a, b, c], 0.2, LIMITS, FLEET_LIMITS) == [(2, "speed")]
    assert t._tracks["u1"].accepted is b


def _both_paths(setup_states: list[UavState], lim_before: dict[str | None, PlausibilityLimits],
                new: UavState, lim_after: dict[str | None, PlausibilityLimits]) -> list[object]:  # fmt: skip
    """The verdict on ``new`` after ``setup_states`` (0.1 s apart), compiled and in Python."""
    verdicts: list[object] = []
    for usual in (plausible._usual, None):
        saved = plausible._usual
        plausible._usual = usual
        try:
            t = PlausibilityTracker()
            for k, s in enumerate(setup_states):
                assert t.check_many([s], 0.1 * k, lim_before, FLEET_LIMITS) == []
            verdicts.append(t.check_many([new], 0.1 * len(setup_states), lim_after, FLEET_LIMITS))
        finally:
            plausible._usual = saved
    return verdicts


def test_a_lead_taken_at_another_time_scale_is_not_compared() -> None:
    """m1 at 1x, then its time scale set to 2x: a state whose t_s leapt 5 s over 0.1 s of stamps is a time
    jump on both paths (the lead taken at 1x does not forgive it at 2x)."""
    before = [state("u1", k, 0.1 * k, STAMP0 + k * 100_000_000, 2.0 * k, 0.0, 0.0, "m1") for k in range(3)]
    new = state("u1", 3, 5.2, STAMP0 + 300_000_000, 6.0, 0.0, 0.0, "m1")
    assert _both_paths(before, LIMITS, new, RESCALED) == [[(0, "time_jump")]] * 2


@pytest.mark.parametrize(("turn_rad", "want"), [(3.0, []), (3.13, [(0, "turn")])])
def test_a_turn_bound_just_below_pi_is_judged_on_both_paths(turn_rad: float, want: list[object]) -> None:
    """1.5 x 3 rad/s x 0.68 s + 0.05 = 3.11 rad allowed, just below pi: 3.13 rad is a turn, 3.0 is not."""
    lim: dict[str | None, PlausibilityLimits] = {"m1": PlausibilityLimits(speed_max_mps=200.0, turn_rate_max_radps=3.0)}
    before = [state("u1", 0, 0.0, STAMP0, 0.0, 0.0, 0.1, "m1")]
    new = state("u1", 1, 0.68, STAMP0 + 680_000_000, 10.0, 0.0, 0.1 + turn_rad, "m1")
    assert _both_paths(before, lim, new, lim) == [want, want]
