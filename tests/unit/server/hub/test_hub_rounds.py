"""State frames wait for their round (server.hub.buffers module docstring), on a simulated clock.

A round is the samples of one instant of a mission (one ``t_s``); the fleets here publish every
100 ms of mission time and their samples reach the hub spread over tens of ms, as from agent
hosts that publish one vehicle after another. The simulated ticker behaves as the hub's: it
flushes when woken by a completed round or at :meth:`Subscription.wake_s`.
"""

from __future__ import annotations

import asyncio
import bisect
import itertools
import math
import random
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from server.clock import ManualClock
from server.hub import buffers
from server.hub import fanout as hub_module
from server.hub.buffers import (
    CATCH_UP_PERIODS,
    EXPECT_WINDOW_S,
    FLUSH_SLACK_S,
    HOLD_PERIODS,
    MAX_AGE_PERIODS,
    Subscription,
)
from server.hub.fanout import Hub
from tests.unit.server.hub.test_hub import FakeSocket, _connect, _run, _until

PERIOD_S = 0.1
STEP_S = 0.001


def _state(uav_id: str, k: int, *, t_s: float | None = None) -> dict[str, Any]:
    return {"uav_id": uav_id, "seq": k, "t_s": round(k * PERIOD_S, 9) if t_s is None else t_s, "x_m": float(k)}


Arrivals = dict[int, list[tuple[str, int]]]
"""Simulation step (ms) -> the (uav_id, round k) samples arriving in it."""


def _fleet(uavs: list[str], rounds: int, delay_ms: Callable[[int, int], int | None], *, start_ms: int = 0) -> Arrivals:
    """Round k is stamped at start_ms + 100 k ms; UAV i's sample of it arrives delay_ms(i, k) later (None: never)."""
    out: Arrivals = {}
    for k in range(rounds):
        for i, uav in enumerate(uavs):
            d = delay_ms(i, k)
            if d is not None:
                out.setdefault(start_ms + 100 * k + d, []).append((uav, k))
    return out


def _simulate(
    sub: Subscription,
    arrivals: Arrivals,
    end_ms: int,
    *,
    each_ms: Callable[[int], None] | None = None,
    events: list[Any] | None = None,
) -> list[tuple[float, list[dict[str, Any]]]]:
    """Step a millisecond clock: offer what arrives, flush when woken by a completed round or when due.
    ``each_ms(ms)`` runs first in every step (to offer events); flushed events go to ``events``."""
    frames: list[tuple[float, list[dict[str, Any]]]] = []
    for ms in range(end_ms):
        now = ms * STEP_S
        if each_ms is not None:
            each_ms(ms)
        batch = [(uav, _state(uav, k)) for uav, k in arrivals.get(ms, [])]
        woken = sub.offer_states(batch, now_s=now) if batch else False
        if woken or sub.due(now):
            for message in sub.flush(now):
                if message["op"] == "state":
                    frames.append((now, message["samples"]))
                elif message["op"] == "event" and events is not None:
                    events.append(message["event"])
    return frames


def _waits_ms(frames: list[tuple[float, list[dict[str, Any]]]], arrivals: Arrivals) -> list[float]:
    """For every sample delivered: frame time minus its arrival time (ms)."""
    arrived = {(uav, k): ms for ms, items in arrivals.items() for uav, k in items}
    return sorted((t / STEP_S - arrived[(s["uav_id"], s["seq"])]) for t, samples in frames for s in samples)


def _assert_rate(times: list[float], period_s: float = PERIOD_S) -> None:
    """The hub's rate (server.hub.buffers module docstring): n frames span at least (n - 1) periods less
    CATCH_UP_PERIODS of one and the slack — so at most the rate on average, one more in any second,
    none closer than a quarter period. Checked for every pair of frames (in one pass: frame j against the
    latest schedule offset, ``t - index * period``, of the frames before it)."""
    allowance_s = CATCH_UP_PERIODS * period_s + FLUSH_SLACK_S + 1e-9
    ahead = -math.inf
    for j, t in enumerate(times):
        assert t - j * period_s >= ahead - allowance_s, f"frame {j} at {t:.3f} s: faster than the rate"
        ahead = max(ahead, t - j * period_s)
    for i, t in enumerate(times):  # the same, read as frames per second
        assert bisect.bisect_left(times, t + 1.0) - i <= round(1.0 / period_s) + 1
    gap_s = (1.0 - CATCH_UP_PERIODS) * period_s - FLUSH_SLACK_S - 1e-9
    assert min((b - a for a, b in itertools.pairwise(times)), default=1.0) >= gap_s


def _p(values: list[float], q: float) -> float:
    return values[min(len(values) - 1, int(len(values) * q))]


def _jittered_fleet() -> tuple[dict[tuple[int, int], int], Arrivals]:
    """20 UAVs, 50 rounds from 3 ms on, each sample 20-60 ms late (seeded): (delays by (UAV, round), arrivals)."""
    rng = random.Random(7)
    uavs = [f"u-{i:02d}" for i in range(20)]
    delays = {(i, k): rng.randint(20, 60) for i in range(20) for k in range(50)}
    return delays, _fleet(uavs, 50, lambda i, k: delays[(i, k)], start_ms=3)


def test_frames_leave_when_their_round_is_complete_never_faster_than_the_rate() -> None:
    """20 UAVs, 50 rounds, each sample 20-60 ms late (seeded): frames are whole rounds, sent on the last arrival."""
    delays, arrivals = _jittered_fleet()
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames = _simulate(sub, arrivals, 5200)

    _assert_rate([t for t, _ in frames])  # never faster than 10/s
    assert len(frames) >= 40  # of 50 rounds: a skipped round (its frame would be late) is rare
    whole = [samples for _, samples in frames if len({s["seq"] for s in samples}) == 1 and len(samples) == 20]
    assert len(whole) >= 0.9 * len(frames)  # one instant of the whole formation per frame
    for t, samples in frames[1:]:
        k = samples[0]["seq"]
        last_ms = 3 + 100 * k + max(delays[(i, k)] for i in range(20))
        assert round(t / STEP_S) >= last_ms or len({s["seq"] for s in samples}) > 1
    waits = _waits_ms(frames[1:], arrivals)
    # a sample waits for the rest of its round (<= 40 ms here, ~20 on average), plus at most a quarter
    # period when the previous frame left late; a free-running 10 Hz timer: 0-100 ms, mean 50 (below)
    assert sum(waits) / len(waits) <= 30.0 and waits[-1] <= 40.0 + 25.0 + 1.0


def test_a_free_running_timer_would_wait_half_a_period_on_average() -> None:
    """The same fleet without t_s (no rounds): frames on the period grid, whatever the data's phase."""
    _, arrivals = _jittered_fleet()
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames: list[tuple[float, list[dict[str, Any]]]] = []
    for ms in range(5200):
        now = ms * STEP_S
        batch = [(uav, _state(uav, k, t_s=float("nan"))) for uav, k in arrivals.get(ms, [])]
        if batch:
            assert sub.offer_states(batch, now_s=now) is False  # no round to complete
        frames.extend((now, m["samples"]) for m in sub.flush(now) if m["op"] == "state")
    times = [t for t, _ in frames]
    assert all(abs(b - a - PERIOD_S) <= STEP_S + 1e-9 for a, b in itertools.pairwise(times))
    # each sample waits for the next tick of the 10 Hz grid: here 37-77 ms, whatever its round
    waits = _waits_ms(frames, arrivals)
    assert waits[0] >= 37.0 and sum(waits) / len(waits) >= 50.0


def test_samples_off_any_common_grid_go_on_the_period() -> None:
    """Each UAV stamps its own t_s (its own clock, 0-99 ms off the others'): no rounds, no holding."""
    rng = random.Random(3)
    offsets = {f"u-{i}": rng.randint(0, 99) for i in range(8)}
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    times: list[float] = []
    for ms in range(3000):
        now = ms * STEP_S
        batch = [(u, _state(u, ms // 100, t_s=ms / 1000)) for u, off in offsets.items() if ms % 100 == off]
        if batch:
            sub.offer_states(batch, now_s=now)
        if sub.due(now) and any(m["op"] == "state" for m in sub.flush(now)):
            times.append(now)
    assert len(times) >= 29
    assert all(abs(b - a - PERIOD_S) <= STEP_S + 1e-9 for a, b in itertools.pairwise(times))


def test_one_uav_far_ahead_in_time_sends_frames_on_the_period_until_it_stops() -> None:
    """u-x stamps t_s 1000 s ahead of its mission for 1 s: the others' rounds can never be newest.
    Frames then go on the period (none held back); 0.5 s after u-x stops, rounds work again."""
    uavs = [f"u-{i}" for i in range(6)]
    arrivals = _fleet(uavs, 40, lambda i, k: 10 + 2 * i)
    rogue = {ms: [("u-x", k)] for k in range(10, 20) for ms in [100 * k + 5]}
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames: list[tuple[float, list[dict[str, Any]]]] = []
    for ms in range(4100):
        now = ms * STEP_S
        batch = [(uav, _state(uav, k)) for uav, k in arrivals.get(ms, [])]
        batch += [(uav, _state(uav, k, t_s=1000.0 + k * PERIOD_S)) for uav, k in rogue.get(ms, [])]
        woken = sub.offer_states(batch, now_s=now) if batch else False
        if woken or sub.due(now):
            frames.extend((now, m["samples"]) for m in sub.flush(now) if m["op"] == "state")
    times = [t for t, _ in frames]
    _assert_rate(times)
    during = [b - a for a, b in itertools.pairwise(times) if 1.2 < a < 2.0]
    assert during and max(during) <= PERIOD_S + FLUSH_SLACK_S + STEP_S  # on the period, never held
    after = [(t, samples) for t, samples in frames if 1.905 + EXPECT_WINDOW_S + 2 * PERIOD_S < t < 3.9]
    assert len(after) >= 10
    for t, samples in after:  # whole rounds of the six again, each sent as its last sample (+20 ms) came
        assert [s["uav_id"] for s in samples] == uavs and len({s["seq"] for s in samples}) == 1
        assert -1e-9 <= t - (samples[0]["seq"] * PERIOD_S + 0.020) <= MAX_AGE_PERIODS * PERIOD_S + STEP_S


def test_a_silent_uav_holds_frames_back_half_a_period_then_is_no_longer_expected() -> None:
    uavs = [f"u-{i}" for i in range(5)]
    arrivals = _fleet(uavs, 40, lambda i, k: None if i == 4 and k >= 10 else 10 + 2 * i)
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames = _simulate(sub, arrivals, 4100)
    times = [t for t, _ in frames]
    _assert_rate(times)
    # after u-4 goes silent (its last sample at 1.018 s) frames wait for it at most half a period ...
    held = [b - a for a, b in itertools.pairwise(times) if 1.0 < a < 1.0 + EXPECT_WINDOW_S]
    assert held and max(held) <= PERIOD_S * (1 + HOLD_PERIODS) + 0.002
    assert any(gap > PERIOD_S + 0.02 for gap in held)
    # ... until it is no longer expected: then every frame is a whole round of the four, sent when its
    # last sample (u-3's, at +16 ms) comes or, when a held frame set the schedule a little later than
    # that, on the schedule: at most a quarter period later (here 3 ms)
    late = [(t, samples) for t, samples in frames if 1.018 + EXPECT_WINDOW_S + 2 * PERIOD_S < t < 3.9]
    assert len(late) >= 15
    for t, samples in late:
        assert [s["uav_id"] for s in samples] == uavs[:4] and len({s["seq"] for s in samples}) == 1
        assert -1e-9 <= t - (samples[0]["seq"] * PERIOD_S + 0.016) <= MAX_AGE_PERIODS * PERIOD_S + STEP_S


@pytest.mark.parametrize("late_ms", [40, 60, 75])
def test_a_late_round_costs_no_frame_when_the_next_can_catch_up(late_ms: int) -> None:
    """Round 15 arrives late_ms late, the others 10 ms: every round gets its frame, each sent as it
    completes. Round 16 completes less than a period after round 15's frame: with one period between
    frames it would wait until round 15's frame + 100 ms, be 30-65 ms old, and be skipped (below).
    (Rounds 0-1: the subscription's first flush, of nothing, set the schedule.)"""
    uavs = [f"u-{i}" for i in range(4)]
    arrivals = _fleet(uavs, 40, lambda i, k: late_ms if k == 15 else 10)
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames = _simulate(sub, arrivals, 4100)
    _assert_rate([t for t, _ in frames])
    by_round = {samples[-1]["seq"]: t for t, samples in frames}
    assert set(range(2, 40)) <= set(by_round)
    assert by_round[15] == pytest.approx(1.5 + late_ms / 1000)
    for k in range(16, 40):  # round 16 catches up on its schedule (1.5 s + late_ms + 100 ms) by 40-75 ms
        assert -1e-9 <= by_round[k] - (k * PERIOD_S + 0.010) <= STEP_S + 1e-9


def test_with_one_period_between_frames_a_late_round_cost_the_next_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """The rule before catching up (CATCH_UP_PERIODS = 0): the same 60 ms late round skips round 16."""
    monkeypatch.setattr(buffers, "CATCH_UP_PERIODS", 0.0)
    uavs = [f"u-{i}" for i in range(4)]
    frames = _simulate(
        Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0),
        _fleet(uavs, 40, lambda i, k: 60 if k == 15 else 10),
        4100,
    )
    sent = {samples[-1]["seq"] for _, samples in frames}
    assert 16 not in sent and set(range(2, 40)) - {16} <= sent


def test_a_very_late_round_does_not_make_every_later_frame_late() -> None:
    """Round 15 arrives 95 ms late, the next ones 5 ms: no round is lost, and later frames leave at
    most a quarter period after their round (here 15 ms, and never more: the lag does not add up)."""
    uavs = [f"u-{i}" for i in range(4)]
    arrivals = _fleet(uavs, 40, lambda i, k: 95 if k == 15 else 5)
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames = _simulate(sub, arrivals, 4100)
    _assert_rate([t for t, _ in frames])
    by_round = {samples[-1]["seq"]: t for t, samples in frames}
    assert by_round[15] == pytest.approx(1.595)  # the late round, sent when it was complete
    # round 16 (complete at 1.605) may not leave before 1.620: its schedule (1.695) less three quarters
    # of a period. It is then 15 ms old, fresh enough (a quarter period): sent. The schedule keeps the
    # 90 ms that round 15 came later than the others, less the 75 ms of catching up: each later frame
    # leaves 15 ms after its round (at 10 rounds a second, as fast as the rate, that is not made up
    # without skipping a round — which the hub does only for a lag over a quarter period)
    assert by_round[16] == pytest.approx(1.620)
    for k in range(17, 40):
        assert by_round[k] - (k * PERIOD_S + 0.005) == pytest.approx(0.015, abs=STEP_S + 1e-9)


def _two_hosts(rounds: int, seed: int) -> tuple[dict[int, float], Arrivals]:
    """Two agent hosts of 10 UAVs at 10 Hz, rougher than measured with 1000 UAVs (docs/capacity.md):
    a host's samples of a round arrive 10-30 ms after its instant, spread over 10 ms, and one round in
    eight of a host 30-80 ms later still (the host or the station busy). Under the rule before catching
    up this loses ~25 % of the rounds, the real fleet lost 8 %. (Completion s of each round, arrivals.)"""
    rng = random.Random(seed)
    out: Arrivals = {}
    done: dict[int, float] = {}
    for k in range(rounds):
        last = 0
        for host in ("a", "b"):
            base = rng.randint(10, 30) + (rng.randint(30, 80) if rng.random() < 1 / 8 else 0)
            for i in range(10):
                ms = 100 * k + base + rng.randint(0, 10)
                out.setdefault(ms, []).append((f"{host}-{i}", k))
                last = max(last, ms)
        done[k] = last * STEP_S
    return done, out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_jittered_10hz_round_source_gets_a_frame_per_round(seed: int) -> None:
    """60 s of 10 Hz rounds from two jittery hosts, with events: >= 95 % of the rounds reach a frame of
    their own (whole, one instant), at most 10 frames a second on average and one more in any second,
    each sent at most a quarter period after its round completed, and every event delivered in order."""
    done, arrivals = _two_hosts(600, seed)
    sub = Subscription("m-1", ["state", "events"], max_rate_hz=10.0, max_events=64, now_s=0.0)
    flushed: list[dict[str, int]] = []
    frames = _simulate(
        sub, arrivals, 60_200, each_ms=lambda ms: None if ms % 37 else sub.offer_event({"n": ms}), events=flushed
    )
    events = [e["n"] for e in flushed]
    times = [t for t, _ in frames]
    _assert_rate(times)
    whole = {ss[0]["seq"]: t for t, ss in frames if len(ss) == 20 and len({s["seq"] for s in ss}) == 1}
    assert len(whole) >= 0.95 * 600, f"{600 - len(whole)} of 600 rounds without a frame of their own"
    assert len(frames) / (times[-1] - times[0]) <= 10.0 + 1e-9
    for k, t in whole.items():
        if k >= 2:  # rounds 0-1: the subscription's first flush, of nothing, set the schedule
            assert -1e-9 <= t - done[k] <= MAX_AGE_PERIODS * PERIOD_S + STEP_S + 1e-9
    offered = list(range(0, 60_200, 37))
    # each event in the next flush; the last ones are held for the flush after the simulated minute
    assert events == offered[: len(events)] and offered[len(events) :] == [n for n in offered if n > times[-1] * 1000]
    assert sub.unreported_drops == 0


def test_the_jittered_source_lost_rounds_with_one_period_between_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same source under the rule before catching up: fewer than 95 % of the rounds got a frame
    (the 9.1 frames/s measured; docs/capacity.md) — so the test above can tell the rules apart."""
    monkeypatch.setattr(buffers, "CATCH_UP_PERIODS", 0.0)
    _, arrivals = _two_hosts(600, 1)
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    rounds = {samples[0]["seq"] for _, samples in _simulate(sub, arrivals, 60_200) if len(samples) == 20}
    assert len(rounds) < 0.95 * 600


@pytest.mark.parametrize("every_ms", [50, 67, 85])
def test_rounds_faster_than_the_rate_go_on_the_period(every_ms: int) -> None:
    """Rounds every 50-85 ms (a mission at time scale 1.2-2) to a 10 Hz subscription: no catching up
    (the rounds come faster than the rate), so at least one period between frames, each the newest
    round complete (and sent only when it is fresh, so frames come every 100-150 ms)."""
    uavs = [f"u-{i}" for i in range(6)]
    arrivals: Arrivals = {}
    for k in range(400):
        for i, uav in enumerate(uavs):
            arrivals.setdefault(every_ms * k + 5 + 2 * i, []).append((uav, k))
    sub = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    frames = _simulate(sub, arrivals, every_ms * 400)
    times = [t for t, _ in frames]
    _assert_rate(times)
    assert min(b - a for a, b in itertools.pairwise(times)) >= PERIOD_S - FLUSH_SLACK_S - 1e-9
    assert 0.7 * (times[-1] - times[0]) / PERIOD_S <= len(frames) <= (times[-1] - times[0]) / PERIOD_S + 1
    for _, samples in frames[1:]:
        assert len(samples) == 6 and len({s["seq"] for s in samples}) == 1


def test_slow_client_rate_is_kept_with_rounds() -> None:
    """A 2 Hz subscription to a 10 Hz fleet: one frame per 0.5 s, each with the newest whole round."""
    uavs = [f"u-{i}" for i in range(6)]
    arrivals = _fleet(uavs, 40, lambda i, k: 5 + 3 * i)
    sub = Subscription("m-1", ["state"], max_rate_hz=2.0, max_events=16, now_s=0.0)
    frames = _simulate(sub, arrivals, 4000)
    times = [t for t, _ in frames]
    assert 7 <= len(frames) <= 9 and min(b - a for a, b in itertools.pairwise(times)) >= 0.5 - 1e-9
    for t, samples in frames[1:]:
        assert len(samples) == 6 and len({s["seq"] for s in samples}) == 1
        assert t - samples[0]["seq"] * PERIOD_S <= 0.1 + 0.02  # the newest round complete by then


def test_events_and_metrics_ride_with_the_round_and_are_not_held_without_uavs() -> None:
    sub = Subscription("m-1", ["state", "events"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    assert sub.flush(0.0) == []
    sub.offer_event({"n": 1})
    assert sub.due(0.1)  # nobody expected yet: events go on the period
    assert [m["op"] for m in sub.flush(0.1)] == ["event"]
    sub.offer_states([("u-1", _state("u-1", 2)), ("u-2", _state("u-2", 2))], now_s=0.2)
    assert [m["op"] for m in sub.flush(0.2)] == ["state"]
    sub.offer_event({"n": 2})
    assert not sub.due(0.3) and sub.wake_s() == pytest.approx(0.4)  # waits for the next round, a period at most
    assert sub.offer_states([("u-1", _state("u-1", 3))], now_s=0.31) is False
    assert sub.offer_states([("u-2", _state("u-2", 3))], now_s=0.32) is True  # round 3 complete
    assert [m["op"] for m in sub.flush(0.32)] == ["state", "event"]


def _rounds(uavs: list[str], k0: int) -> Iterator[list[dict[str, Any]]]:
    for k in itertools.count(k0):
        yield [_state(u, k) for u in uavs]


def test_hub_sends_a_completed_round_without_waiting_for_its_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """One frame per 10 s and a clock that only the test moves: the ticker sleeps for seconds, so only
    the wake-up of a completed round can send the second frame within the test's 3 s."""
    monkeypatch.setattr(hub_module, "_IDLE_TICK_S", 60.0)

    async def main() -> None:
        clock = ManualClock(monotonic_s=100.0)
        hub = Hub(version="t", clock=clock)
        sock = FakeSocket()
        task = await _connect(hub, sock)
        subscribe = {"op": "subscribe", "mission_id": "m-1", "channels": ["state"], "max_rate_hz": 0.1}
        sock.send(subscribe)
        await _until(lambda: "subscribed" in sock.ops())  # its first (empty) flush was at 100 s
        rounds = _rounds(["u-1", "u-2", "u-3"], 1)
        clock.advance(10.0)
        hub.publish_states("m-1", next(rounds))
        sock.send(subscribe)  # a repeated subscribe wakes the ticker: nobody was expected, so it is due
        await _until(lambda: sock.ops().count("state") == 1)
        clock.advance(10.5)  # 120.5 s: a frame is allowed since 120 s; from now on the clock stands still
        second = next(rounds)
        hub.publish_states("m-1", second[:2])
        await asyncio.sleep(0.3)
        assert sock.ops().count("state") == 1  # round incomplete: held (until 125 s, which never comes)
        # the last sample of the round, from another thread, as the station's producers publish
        await asyncio.to_thread(hub.publish_states, "m-1", second[2:])
        await _until(lambda: sock.ops().count("state") == 2)
        frame = [m for m in sock.sent if m["op"] == "state"][1]
        assert [(s["uav_id"], s["seq"]) for s in frame["samples"]] == [("u-1", 2), ("u-2", 2), ("u-3", 2)]
        sock.incoming.put_nowait({"type": "websocket.disconnect", "code": 1000})
        await asyncio.wait_for(task, 3.0)

    _run(main)
