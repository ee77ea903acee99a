"""A batch of one round offered as a whole (Subscription.offer_round, what the hub does with the usual
burst) leaves a subscription exactly as offering its samples one by one does: the same wake-ups, the
same frames, the same bookkeeping, through new rounds, late samples, silent rounds and flushes; and
the hub's reading of a batch of structs (ids and instant in C passes) changes none of it."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.clock import ManualClock
from server.hub.batch import batch_round, state_ids
from server.hub.buffers import RoundOffer, Subscription, round_key
from server.hub.fanout import Hub
from tests.unit.protocol.test_protocol_codec import state
from tests.unit.server.hub.test_hub import FakeSocket, _until

UAVS = ["u-1", "u-2", "u-3", "u-4"]

_offer = st.tuples(
    st.just("offer"),
    st.lists(st.tuples(st.sampled_from(UAVS), st.sampled_from([0.0, 0.1, 0.2, 0.3, 5.0])), max_size=6),
    st.booleans(),  # all of the batch in the round of its first sample
)
_flush = st.tuples(st.just("flush"), st.just([]), st.just(False))
_steps = st.lists(st.tuples(st.one_of(_offer, _flush), st.sampled_from([0.0, 0.004, 0.05, 0.1, 0.7])), max_size=40)


def _snapshot(sub: Subscription) -> dict[str, Any]:
    return {k: (list(v) if k == "_starts" else v) for k, v in vars(sub).items()}


@settings(max_examples=300, deadline=None)
@given(steps=_steps)
def test_a_round_offered_whole_equals_its_samples_one_by_one(steps: list[tuple[tuple[str, Any, bool], float]]) -> None:
    one_by_one = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    whole = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    now = 0.0
    for (op, batch, same_round), dt in steps:
        now += dt
        if op == "flush":
            assert one_by_one.flush(now) == whole.flush(now)
        else:
            if same_round and batch:
                batch = [(u, batch[0][1]) for u, _ in batch]
            samples = [{"uav_id": u, "t_s": t, "x_m": float(i)} for i, (u, t) in enumerate(batch)]
            ids = [u for u, _ in batch]
            keys = [round_key(s) for s in samples]
            a = one_by_one.offer_keyed(list(zip(ids, samples, keys, strict=True)), now_s=now)
            if keys and keys.count(keys[0]) == len(keys) and keys[0] is not None:
                b = whole.offer_round(RoundOffer(ids, samples, keys[0], now_s=now))
            else:
                b = whole.offer_keyed(list(zip(ids, samples, keys, strict=True)), now_s=now)
            assert a == b
        assert _snapshot(one_by_one) == _snapshot(whole)


def test_a_subscription_without_states_takes_nothing_whole() -> None:
    sub = Subscription("m-1", ["events"], max_rate_hz=10.0, max_events=16, now_s=0.0)
    assert sub.offer_round(RoundOffer(["u-1"], [{"uav_id": "u-1", "t_s": 0.0}], 0, now_s=0.0)) is False
    assert sub.flush(1.0) == []


_NAN = math.nan
_instants = st.sampled_from([0.1, 0.1000004, 0.2, 0.3, 5.0, _NAN])
_struct_batches = st.lists(
    st.lists(st.tuples(st.sampled_from(UAVS), _instants), max_size=6).map(
        lambda batch: batch if not batch or len(batch) % 2 else [(u, batch[0][1]) for u, _ in batch]
    ),  # every other batch one instant, as an agent host sends a round
    max_size=12,
)


@settings(max_examples=150, deadline=None)
@given(batches=_struct_batches)
def test_the_hub_offers_struct_batches_as_one_by_one(batches: list[list[tuple[str, float]]]) -> None:
    """Hub.publish_states reads a batch of structs in C passes (ids, one instant): the subscription it
    feeds ends up as one fed the same samples one by one, with each sample's own round."""

    async def main() -> None:
        clock = ManualClock()
        hub = Hub(version="t", clock=clock)
        sock = FakeSocket()
        task = asyncio.create_task(hub.serve(sock, "tester"))
        sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["state"], "max_rate_hz": 10})
        await _until(lambda: "subscribed" in sock.ops())
        (in_hub,) = hub._by_mission["m-1"].values()
        alone = Subscription("m-1", ["state"], max_rate_hz=10.0, max_events=256, now_s=clock.monotonic_s())
        alone.next_due_s = in_hub.next_due_s
        for k, batch in enumerate(batches):
            clock.advance(0.05)
            samples = [state(uav_id=u, t_s=t, seq=k) for u, t in batch]
            hub.publish_states("m-1", samples)  # no await in between: the hub's ticker does not flush
            alone.offer_keyed([(s.uav_id, s, round_key(s)) for s in samples], now_s=clock.monotonic_s())
            assert _snapshot(in_hub) == _snapshot(alone)
        sock.incoming.put_nowait({"type": "websocket.disconnect", "code": 1000})
        await asyncio.wait_for(task, 3.0)

    asyncio.run(main())


def test_a_batch_read_in_c_passes_still_refuses_a_sample_without_an_id() -> None:
    hub = Hub(version="t")
    with pytest.raises(ValueError, match="needs a 'uav_id' string"):
        hub.publish_states("m-1", [state(), {"t_s": 0.1}])
    with pytest.raises(ValueError, match="needs a 'uav_id' string"):
        hub.publish_states("m-1", [state(), state(uav_id=7)])  # a struct is not validated on init
    assert state_ids([state(), state(uav_id="uav-2")]) == (["uav-1", "uav-2"], True)
    assert state_ids([state(), {"uav_id": "d"}]) == (["uav-1", "d"], False)
    assert state_ids([]) == ([], True)


def test_a_batch_is_one_round_when_its_samples_share_one() -> None:
    same = [state(t_s=0.1), state(t_s=0.1, uav_id="uav-2")]
    assert batch_round(same, structs=True) == (100, [])  # one pass: the very same instant
    assert batch_round(same, structs=False) == (100, [100, 100])  # the loop says the same
    near = [state(t_s=0.1), state(t_s=0.1000004)]
    assert batch_round(near, structs=True) == (100, [100, 100])  # one round, found per sample
    assert batch_round([state(t_s=0.1), state(t_s=0.2)], structs=True) == (None, [100, 200])
    assert batch_round([state(t_s=_NAN)], structs=True) == (None, [None])
    assert batch_round([{"uav_id": "u", "t_s": 0.3}], structs=False) == (300, [300])
    assert batch_round([], structs=True) == (None, [])
