"""A batch of one round offered as a whole (Subscription.offer_round, what the hub does with the usual
burst) leaves a subscription exactly as offering its samples one by one does: the same wake-ups, the
same frames, the same bookkeeping, through new rounds, late samples, silent rounds and flushes."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from server.hub.buffers import RoundOffer, Subscription, round_key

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
