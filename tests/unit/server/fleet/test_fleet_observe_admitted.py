"""FleetRegistry.observe_admitted (what a drain of the inbox applies in one loop) leaves the registry
exactly as admits + observe_state of each state one by one: the same records, the same refusals,
receipt times never moved back, with tokenless admission on or off."""

from __future__ import annotations

import dataclasses
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from server.clock import ManualClock
from server.fleet.registry import FleetRegistry
from tests.unit.protocol.test_protocol_codec import state

_items = st.lists(
    st.tuples(st.sampled_from(["u-1", "u-2", "u-3", "stranger"]), st.floats(0.0, 10.0), st.integers(0, 10**6)),
    max_size=12,
)


def _records(registry: FleetRegistry) -> dict[str, dict[str, Any]]:
    return {r.uav_id: {f.name: getattr(r, f.name) for f in dataclasses.fields(r)} for r in registry.records()}


@settings(max_examples=200, deadline=None)
@given(batches=st.lists(_items, max_size=6), tokenless=st.booleans())
def test_a_drain_in_one_loop_equals_one_state_at_a_time(
    batches: list[list[tuple[str, float, int]]], tokenless: bool
) -> None:
    clock = ManualClock()
    one, bulk = (FleetRegistry(clock=clock, admit_tokenless=tokenless) for _ in range(2))
    for registry in (one, bulk):  # two UAVs known through their tokens
        registry.observe_liveliness("u-1", True, mono_s=0.0, wall_ns=1)
        registry.observe_liveliness("u-2", True, mono_s=0.0, wall_ns=1)
    for k, batch in enumerate(batches):
        items = [(state(uav_id=u, seq=k), (mono_s, wall_ns)) for u, mono_s, wall_ns in batch]
        for s, (mono_s, wall_ns) in items:
            if one.admits(s.uav_id):
                one.observe_state(s, mono_s=mono_s, wall_ns=wall_ns)
        bulk.observe_admitted(items)
        assert _records(bulk) == _records(one)
        assert bulk.unknown_states == one.unknown_states
