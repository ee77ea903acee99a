"""The station's plausibility gate (issue 15): StateGate and GatedStates in front of the consumers,
SeqCounter counters under a spoofed sequence (nothing quarantined is stored), the registry's
admission of UAVs by token, the inbox hand-over of quarantines, and the implausible_state alert."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest

from protocol import UavState
from protocol.mission import MissionSpec
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.ingest.states import GatedStates, LiveBuffer, SeqCounter, StateGate, mission_limits, store
from server.live.monitor import MissionMonitor
from server.store import TelemetryWriter, repo
from sim_core.formation import plan_formation

StateFactory = Callable[..., UavState]
STAMP0 = 1_700_000_000_000_000_000


class Genuine:
    """A UAV flying east at 20 m/s, a state every 0.1 s (mission, stamp and receipt clocks alike)."""

    def __init__(self, make_state: StateFactory, uav_id: str = "uav-1", mission_id: str | None = "m1") -> None:
        self.make, self.uav_id, self.mission_id, self.k = make_state, uav_id, mission_id, 0

    def next(self) -> UavState:
        k, self.k = self.k, self.k + 1
        t = 0.1 * k
        return self.make(self.uav_id, 300.0 + 2.0 * k, 0.0, seq=k, t_s=t, stamp_ns=STAMP0 + round(t * 1e9),
                         mission_id=self.mission_id, mode="tracking")  # fmt: skip

    @property
    def clock_s(self) -> float:
        return 0.1 * self.k


def spoof(make_state: StateFactory, genuine: Genuine, seq: int) -> UavState:
    """The issue's spoof: uav-1 at (5000, 0), stamped now, with a seq of the liar's choice."""
    t = genuine.clock_s
    return make_state("uav-1", 5000.0, 0.0, seq=seq, t_s=t, stamp_ns=STAMP0 + round(t * 1e9),
                      mission_id="m1", mode="tracking")  # fmt: skip


def _fly(make_state: StateFactory, *, spoofs: bool) -> tuple[Genuine, list[list[UavState]]]:
    """100 genuine states; with ``spoofs``, 50 lying ones between states 20..70, seq 0..49."""
    g = Genuine(make_state)
    batches: list[list[UavState]] = []
    for k in range(100):
        batches.append([g.next()])
        if spoofs and 20 <= k < 70:
            batches.append([spoof(make_state, g, k - 20)])
    return g, batches


def test_spoofed_states_are_not_stored_and_leave_the_seq_counters_as_without_them(
    make_state: StateFactory, writer: TelemetryWriter
) -> None:
    clock = [0.0]
    results = {}
    for spoofs in (False, True):
        counter = SeqCounter(StateGate(clock=lambda: clock[0]))
        _, batches = _fly(make_state, spoofs=spoofs)
        for b in batches:
            clock[0] += 0.05
            store(b, counter, writer)
        results[spoofs] = counter.counters()
        assert counter.gate is not None
        assert counter.gate.counts()["speed"] == (50 if spoofs else 0)
    assert results[False] == {"received": 100, "gaps": 0, "out_of_order": 0, "uavs": 1}
    assert results[True] == {**results[False], "received": 150}  # counted as received, nothing else
    assert writer.flush(timeout=10)
    with writer._engine.connect() as conn:
        assert repo.telemetry_count_by_uav(conn, "m1") == {"uav-1": 200}  # 2 x 100 genuine, no spoof


def test_the_gate_keeps_quarantined_states_from_every_consumer_and_notes_them_per_uav(
    make_state: StateFactory,
) -> None:
    bus = InMemoryBus()
    gate = StateGate(clock=lambda: 0.0)
    gated = GatedStates(bus, gate)
    live = LiveBuffer()
    seen: list[UavState] = []
    with gated.on_states(live.on_states), gated.on_state(seen.append):
        g = Genuine(make_state)
        first = g.next()
        bus.inject_states([first, spoof(make_state, g, 1), spoof(make_state, g, 2)])
        assert seen == [first] and live.take() == {"m1": [first]}
        second = g.next()
        bus.inject_state(second)
    assert seen == [first, second]
    assert gate.take_quarantined() == {"uav-1": (2, "speed")}
    assert gate.take_quarantined() == {}
    assert gate.counts() == {"speed": 2, "turn": 0, "seq_back": 0, "time_jump": 0, "restarts": 0}
    gated.close()
    bus.inject_state(g.next())
    assert len(seen) == 2


def test_the_gate_judges_a_mission_with_its_own_limits(make_state: StateFactory) -> None:
    spec = MissionSpec.model_validate({"uavs": [{"id": "uav-1", "position_m": [500, 0]}]})
    lim = mission_limits(spec, 1.0)
    assert lim.speed_max_mps == spec.airspeed_max_mps and lim.time_scale == 1.0
    gate = StateGate(clock=lambda: 0.0)
    a = make_state("uav-1", 300.0, 0.0, seq=0, t_s=1.0, stamp_ns=STAMP0, mission_id="m1", mode="tracking")
    # 100 m in 1 s: possible for the fleet's limits (150 m/s), not for this mission's (30 m/s)
    b = make_state("uav-1", 400.0, 0.0, seq=1, t_s=2.0, stamp_ns=STAMP0 + 10**9, mission_id="m1", mode="tracking")
    assert gate.admit([a, b]) == [a, b]
    gate = StateGate(clock=lambda: 0.0)
    gate.follow([("m1", spec, 1.0)])
    assert list(gate.admit([a, b])) == [a]
    assert gate.counts()["speed"] == 1


def test_a_uav_without_token_is_not_admitted_and_is_counted(make_state: StateFactory, clock: ManualClock) -> None:
    reg = FleetRegistry(clock=clock, admit_tokenless=False)
    bus = InMemoryBus()
    with BusInbox(bus, clock=clock) as inbox:
        bus.inject_state(make_state("intruder-1"))
        inbox.drain_into(reg)
        assert "intruder-1" not in reg and reg.unknown_states == 1
        # a token and a state in the same drain: the token admits the state
        bus.inject_liveliness("uav-1", True)
        bus.inject_state(make_state("uav-1"))
        inbox.drain_into(reg)
        rec = reg.get("uav-1")
        assert rec is not None and rec.last_state is not None and rec.samples == 1
        # an expected UAV (a mission names it) is admitted without a token
        reg.expect("uav-2")
        bus.inject_state(make_state("uav-2"))
        inbox.drain_into(reg)
        assert reg.get("uav-2") is not None and reg.get("uav-2").samples == 1  # type: ignore[union-attr]
    assert reg.ids() == ["uav-1", "uav-2"] and reg.unknown_states == 1


def test_the_inbox_hands_quarantines_to_the_registry(make_state: StateFactory, clock: ManualClock) -> None:
    reg = FleetRegistry(clock=clock)
    bus = InMemoryBus()
    gate = StateGate(clock=lambda: 0.0)
    gated = GatedStates(bus, gate)

    class GatedBus:  # the bus as the station builds it: states through the gate
        on_states = gated.on_states
        on_liveliness = bus.on_liveliness

    with BusInbox(GatedBus(), clock=clock, gate=gate) as inbox:  # type: ignore[arg-type]
        g = Genuine(make_state)
        first = g.next()
        bus.inject_states([first, spoof(make_state, g, 1)])
        inbox.drain_into(reg)
    rec = reg.get("uav-1")
    assert rec is not None and rec.last_state == first
    assert (rec.quarantined, rec.quarantine_kind) == (1, "speed")


def _ring_monitor(**kw: Any) -> tuple[MissionMonitor, list[str]]:
    ids = ["uav-1", "uav-2", "uav-3", "uav-4"]
    uavs = [{"id": u, "position_m": [500 * math.cos(s * math.pi / 2), 500 * math.sin(s * math.pi / 2)]}
            for s, u in enumerate(ids)]  # fmt: skip
    spec = MissionSpec.model_validate({"architecture": "ring", "uavs": uavs, "ordering": "as_listed"})
    plans = plan_formation("ring", ids, [s * math.pi / 2 for s in range(4)])
    return MissionMonitor(spec, ids, plans, mission_id="m1", **kw), ids


def _implausible_events(upd: Any) -> list[tuple[str, dict[str, Any]]]:
    return [e for e in upd.events if e[1].get("kind") == "implausible_state"]


def test_one_implausible_state_alert_per_episode_cleared_once_plausible_for_a_while(
    make_state: StateFactory,
) -> None:
    mon, ids = _ring_monitor(clear_after_s=2.0)
    states = {
        u: make_state(u, 300.0 * math.cos(s * math.pi / 2), 300.0 * math.sin(s * math.pi / 2), mission_id="m1",
                      mode="tracking", slot=s)
        for s, u in enumerate(ids)
    }  # fmt: skip
    links: dict[str, Any] = dict.fromkeys(ids, "active")
    q = {u: (False, 0, "") for u in ids}
    assert _implausible_events(mon.update(states, links, 0.0, q)) == []
    raised = []
    for k in range(1, 11):  # implausible for 1 s, 5 more quarantined per tick
        q["uav-1"] = (True, 5 * k, "speed")
        raised += _implausible_events(mon.update(states, links, 0.1 * k, q))
    assert [(t, d["uav_ids"], d["quarantine_kind"]) for t, d in raised] == [("alert.raised", ["uav-1"], "speed")]
    assert raised[0][1]["detail"] == "5 state(s) quarantined, last for speed"
    assert (
        mon.update(states, links, 1.05, q).metrics["alerts"][0]["detail"] == "50 state(s) quarantined, last for speed"
    )
    q["uav-1"] = (False, 50, "speed")
    later = []
    for k in range(11, 40):
        later += _implausible_events(mon.update(states, links, 0.1 * k, q))
    # implausible last at t = 1.05: cleared 2 s later, at the first update from t = 3.05 on, once
    assert [(t, d["t_s"]) for t, d in later] == [("alert.cleared", pytest.approx(3.1))]


def test_the_registry_holds_a_uav_implausible_for_a_while_in_wall_time(clock: ManualClock) -> None:
    reg = FleetRegistry(clock=clock, implausible_hold_s=5.0)
    reg.observe_liveliness("uav-1", True)
    reg.observe_implausible("intruder-1", 3, "speed")  # unknown: ignored
    assert reg.get("intruder-1") is None
    reg.observe_implausible("uav-1", 3, "speed")
    reg.observe_implausible("uav-1", 2, "turn")
    rec = reg.get("uav-1")
    assert rec is not None and (rec.quarantined, rec.quarantine_kind, rec.implausible) == (5, "turn", True)
    clock.advance(4.9)
    reg.update()
    assert rec.implausible
    clock.advance(0.2)
    reg.update()
    assert not rec.implausible and rec.quarantined == 5


def test_a_gate_that_is_off_admits_every_state_and_counts_none(make_state: StateFactory) -> None:
    """``SKYRING_PLAUSIBILITY_GATE=false`` (to measure the gate's cost): the spoofs pass, nothing is noted."""
    gate = StateGate(clock=lambda: 0.0, enabled=False)
    g = Genuine(make_state)
    batch = [g.next(), spoof(make_state, g, 1), spoof(make_state, g, 2)]
    assert gate.admit(batch) is batch
    assert gate.take_quarantined() == {}
    assert gate.counts() == {"speed": 0, "turn": 0, "seq_back": 0, "time_jump": 0, "restarts": 0}
