"""Fleet registry link states (STYLE liveness: stale after 1 s, lost after 3 s) and the thread-safe inbox."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest

from protocol import UavState
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry, LinkTransition

StateFactory = Callable[..., UavState]
"""The ``make_state`` fixture (conftest)."""


def _links(reg: FleetRegistry) -> dict[str, str]:
    return {r.uav_id: r.link for r in reg.records()}


def test_state_thresholds_active_stale_lost(
    clock: ManualClock, registry: FleetRegistry, make_state: StateFactory
) -> None:
    registry.observe_state(make_state("uav-1", mission_id="m1", mode="tracking"))
    assert registry.update() == [LinkTransition("uav-1", None, "active", "", "m1")]
    clock.advance(0.99)
    assert registry.update() == []
    clock.advance(0.02)  # 1.01 s without a sample
    (t,) = registry.update()
    assert (t.old, t.new, t.reason) == ("active", "stale", "no state for 1.0 s")
    clock.advance(1.97)  # 2.98 s
    assert registry.update() == []
    clock.advance(0.03)  # 3.01 s
    (t,) = registry.update()
    assert (t.uav_id, t.old, t.new, t.mission_id) == ("uav-1", "stale", "lost", "m1")
    assert t.reason == "no state for 3.0 s"
    registry.observe_state(make_state("uav-1"))
    (t,) = registry.update()
    assert (t.old, t.new) == ("lost", "active")


def test_a_fresh_sample_keeps_the_uav_active(
    clock: ManualClock, registry: FleetRegistry, make_state: StateFactory
) -> None:
    registry.observe_state(make_state("uav-1"))
    registry.update()
    for _ in range(50):
        clock.advance(0.1)
        registry.observe_state(make_state("uav-1"))
        assert registry.update() == []
    rec = registry.get("uav-1")
    assert rec is not None and rec.link == "active" and rec.samples == 51
    assert rec.last_seen_ns == clock.wall_ns()


def test_token_deletion_is_lost_at_once_and_sticky_until_the_token_returns(
    clock: ManualClock, registry: FleetRegistry, make_state: StateFactory
) -> None:
    registry.observe_liveliness("uav-1", True)
    registry.observe_state(make_state("uav-1"))
    registry.update()
    clock.advance(0.05)
    registry.observe_liveliness("uav-1", False)
    (t,) = registry.update()
    assert (t.old, t.new, t.reason) == ("active", "lost", "liveliness token deleted")
    registry.observe_state(make_state("uav-1"))  # a sample still in flight after the kill
    assert registry.update() == []
    assert _links(registry) == {"uav-1": "lost"}
    registry.observe_liveliness("uav-1", True)  # the agent came back
    (t,) = registry.update()
    assert (t.old, t.new) == ("lost", "active")


def test_found_by_liveliness_alone_then_stale_without_states(clock: ManualClock, registry: FleetRegistry) -> None:
    registry.observe_liveliness("uav-9", True)
    (t,) = registry.update()
    assert (t.uav_id, t.old, t.new) == ("uav-9", None, "active")
    rec = registry.get("uav-9")
    assert rec is not None and rec.last_state is None and rec.mode is None and rec.mission_id is None
    clock.advance(1.5)
    assert [x.new for x in registry.update()] == ["stale"]
    clock.advance(2.0)
    assert [x.new for x in registry.update()] == ["lost"]


def test_thresholds_are_configurable_and_validated(clock: ManualClock, make_state: StateFactory) -> None:
    reg = FleetRegistry(clock=clock, stale_after_s=0.2, lost_after_s=0.5)
    reg.observe_state(make_state("uav-1"))
    reg.update()
    clock.advance(0.3)
    assert [t.new for t in reg.update()] == ["stale"]
    clock.advance(0.3)
    assert [t.new for t in reg.update()] == ["lost"]
    for bad in ((1.0, 1.0), (0.0, 3.0), (2.0, 1.0), (1.0, float("inf"))):
        with pytest.raises(ValueError, match="stale_after_s < lost_after_s"):
            FleetRegistry(stale_after_s=bad[0], lost_after_s=bad[1])


def test_expected_uav_is_stale_then_lost_unless_heard(
    clock: ManualClock, registry: FleetRegistry, make_state: StateFactory
) -> None:
    registry.expect("uav-1")
    registry.expect("uav-2")
    assert [(t.uav_id, t.new) for t in registry.update()] == [("uav-1", "stale"), ("uav-2", "stale")]
    clock.advance(1.0)
    registry.observe_state(make_state("uav-2"))
    assert [(t.uav_id, t.new) for t in registry.update()] == [("uav-2", "active")]
    clock.advance(2.5)
    registry.observe_state(make_state("uav-2"))
    (t,) = registry.update()
    assert (t.uav_id, t.new) == ("uav-1", "lost") and "not heard" in t.reason
    assert registry.expect("uav-2").link == "active"  # a known UAV is left as it is


def test_explicit_times_override_the_clock(registry: FleetRegistry, make_state: StateFactory) -> None:
    rec = registry.observe_state(make_state("uav-1"), mono_s=5.0, wall_ns=42)
    assert (rec.last_seen_mono_s, rec.last_seen_ns, rec.first_seen_ns) == (5.0, 42, 42)
    registry.update(now_mono_s=5.5)
    assert [t.new for t in registry.update(now_mono_s=6.1)] == ["stale"]
    assert registry.ids("stale") == ["uav-1"] and "uav-1" in registry and len(registry) == 1


def test_late_applied_observations_never_move_last_seen_back(registry: FleetRegistry, make_state: StateFactory) -> None:
    registry.observe_state(make_state("uav-1"), mono_s=10.0, wall_ns=10)
    registry.observe_liveliness("uav-1", True, mono_s=9.0, wall_ns=9)  # received earlier, applied later
    rec = registry.get("uav-1")
    assert rec is not None and (rec.last_seen_mono_s, rec.last_seen_ns) == (10.0, 10)
    assert registry.update(now_mono_s=10.9) == [LinkTransition("uav-1", None, "active", "", None)]


def test_inbox_coalesces_states_and_a_deleted_token_wins_over_queued_samples(
    clock: ManualClock, bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    inbox = BusInbox(bus, clock=clock)
    bus.inject_liveliness("uav-1", True)
    for k in range(5):
        bus.inject_state(make_state("uav-1", x_m=500.0 + k))
    bus.inject_liveliness("uav-1", False)  # deleted after its last sample
    stats = inbox.drain_into(registry)
    assert (stats.states, stats.liveliness, inbox.coalesced) == (1, 2, 4)
    rec = registry.get("uav-1")
    assert rec is not None and rec.last_state is not None and rec.last_state.x_m == 504.0
    assert [t.new for t in registry.update()] == ["lost"]
    inbox.close()
    bus.inject_state(make_state("uav-2"))
    assert inbox.drain_into(registry).states == 0


def test_inbox_stamps_receipt_time_on_arrival(
    clock: ManualClock, bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    with BusInbox(bus, clock=clock) as inbox:
        bus.inject_state(make_state("uav-1"))
        arrived = clock.monotonic_s()
        clock.advance(2.0)  # the owner drains late
        inbox.drain_into(registry)
    rec = registry.get("uav-1")
    assert rec is not None and rec.last_seen_mono_s == arrived
    assert [t.new for t in registry.update()] == ["stale"]


def test_inbox_bounds_the_liveliness_queue(bus: InMemoryBus, registry: FleetRegistry) -> None:
    inbox = BusInbox(bus, max_liveliness=3)
    for k in range(5):
        bus.inject_liveliness(f"uav-{k}", True)
    assert inbox.dropped == 2
    assert inbox.drain_into(registry).liveliness == 3
    assert registry.ids() == ["uav-2", "uav-3", "uav-4"]


def test_inbox_handover_from_other_threads(bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory) -> None:
    inbox = BusInbox(bus)
    states = {u: [make_state(u, x_m=400.0 + k) for k in range(300)] for u in ("a-1", "a-2", "a-3", "a-4")}

    def feed(uav_id: str) -> None:
        for s in states[uav_id]:
            bus.inject_state(s)

    threads = [threading.Thread(target=feed, args=(u,)) for u in states]
    for t in threads:
        t.start()
    drained = 0
    while any(t.is_alive() for t in threads):
        drained += inbox.drain_into(registry).states
    for t in threads:
        t.join(timeout=10)
    drained += inbox.drain_into(registry).states
    assert drained + inbox.coalesced == 4 * 300
    for u in states:
        rec = registry.get(u)
        assert rec is not None and rec.last_state is not None and rec.last_state.x_m == 699.0


def test_while_not_hearing_links_hold_and_ages_count_from_when_hearing_resumes(
    clock: ManualClock, registry: FleetRegistry, make_state: StateFactory
) -> None:
    """set_hearing(False): the state feed is down (the storage worker that relays states restarts):
    silence is no news, so nobody goes stale or lost for it; a deleted token still counts."""
    for u in ("uav-1", "uav-2", "uav-3"):
        registry.observe_state(make_state(u))
        registry.observe_liveliness(u, True)
    registry.update()
    clock.advance(1.5)
    registry.observe_state(make_state("uav-3"))
    assert [(t.uav_id, t.new) for t in registry.update()] == [("uav-1", "stale"), ("uav-2", "stale")]
    registry.set_hearing(False)
    assert not registry.hearing
    clock.advance(30.0)  # far beyond lost_after_s
    assert registry.update() == []
    assert _links(registry) == {"uav-1": "stale", "uav-2": "stale", "uav-3": "active"}
    registry.observe_liveliness("uav-2", False)  # a token deleted while deaf: lost at once
    (t,) = registry.update()
    assert (t.uav_id, t.new, t.reason) == ("uav-2", "lost", "liveliness token deleted")
    registry.set_hearing(True)
    assert registry.update() == []  # the 30 s deaf do not count
    clock.advance(0.5)
    registry.observe_state(make_state("uav-1"))
    assert [(t.uav_id, t.new) for t in registry.update()] == [("uav-1", "active")]
    clock.advance(0.4)  # uav-3 (last sample when the feed went down): 0.9 s of heard silence
    assert registry.update() == []
    clock.advance(0.2)
    assert [(t.uav_id, t.old, t.new) for t in registry.update()] == [("uav-3", "active", "stale")]
    clock.advance(2.0)  # uav-3: 3.1 s of heard silence, uav-1: 2.6 s
    assert [(t.uav_id, t.new, t.reason) for t in registry.update()] == [
        ("uav-1", "stale", "no state for 2.6 s"),
        ("uav-3", "lost", "no state for 3.1 s"),
    ]


def test_inbox_takes_a_batch_with_one_receipt_time(
    clock: ManualClock, bus: InMemoryBus, registry: FleetRegistry, make_state: StateFactory
) -> None:
    inbox = BusInbox(bus, clock=clock)
    batch = [make_state("uav-1"), make_state("uav-2"), make_state("uav-1")]
    inbox.on_states(batch)
    assert inbox.coalesced == 1
    clock.advance(2.0)
    assert inbox.drain_into(registry).states == 2
    rec1, rec2 = registry.get("uav-1"), registry.get("uav-2")
    assert rec1 is not None and rec2 is not None
    assert rec1.last_state is batch[2] and rec2.last_state is batch[1]
    assert rec1.last_seen_mono_s == rec2.last_seen_mono_s == clock.monotonic_s() - 2.0


def test_deafness_can_start_at_the_feeds_last_sign_of_life(
    clock: ManualClock, registry: FleetRegistry, make_state: StateFactory
) -> None:
    """A dead feed noticed late (0.9 s after its last report) is deaf since that report: the 0.6 s
    between the report and the notice do not count in the ages either."""
    registry.observe_state(make_state("uav-1"))
    registry.update()
    clock.advance(0.3)
    last_report = clock.monotonic_s()
    clock.advance(0.6)
    registry.set_hearing(False, last_report)
    clock.advance(4.1)
    registry.set_hearing(True)  # 4.7 s deaf in all: uav-1's age is 0.3 s again
    clock.advance(0.6)
    assert registry.update() == []  # 0.9 s of heard silence
    clock.advance(0.2)
    (t,) = registry.update()
    assert (t.uav_id, t.new, t.reason) == ("uav-1", "stale", "no state for 1.1 s")
