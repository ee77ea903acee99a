"""A state sample's JSON text is encoded once for every client (server.hub.sample_text): the frames'
text is what encoding the whole frame gives, memory stays within two generations, and an object
is never taken for another that had its id."""

from __future__ import annotations

import asyncio
import gc
import math
from collections.abc import Callable
from typing import Any

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.hub import messages as wm
from server.hub.fanout import Hub
from server.hub.sample_text import FrameText, SampleText
from tests.unit.protocol.test_protocol_codec import state
from tests.unit.server.hub.test_hub import FakeSocket, _until


def _whole(message: dict[str, Any]) -> str:
    """The frame encoded in one go, as before the cache."""
    return msgspec.json.Encoder(enc_hook=wm._enc_hook).encode(message).decode()


@settings(max_examples=60, deadline=None)
@given(
    xs=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=6),
    mission=st.sampled_from(["m-1", "mission-2b"]),
    with_dict=st.booleans(),
)
def test_a_state_frame_reads_as_the_whole_frame_encoded(xs: list[float], mission: str, with_dict: bool) -> None:
    samples: list[Any] = [state(uav_id=f"uav-{i}", x_m=x, range_m=None if i % 2 else x) for i, x in enumerate(xs)]
    if with_dict:
        samples.append({"uav_id": "uav-x", "t_s": math.nan, "x_m": 1.5})
    frame = wm.state_frame(mission, samples)
    assert wm.encode(frame) == _whole(frame)  # one client: encoded whole
    assert wm.encode(frame, shared=True) == _whole(frame)
    assert wm.encode(frame, shared=True) == _whole(frame)  # and again, from what was remembered


def test_other_frames_and_odd_samples_take_the_usual_path() -> None:
    event = wm.event_frame("m-1", {"type": "uav.lost", "t": math.inf})
    assert wm.encode(event) == '{"op":"event","mission_id":"m-1","event":{"type":"uav.lost","t":null}}'

    class Odd:
        pass

    odd = wm.state_frame("m-1", [state(), {"odd": Odd()}])
    with pytest.raises(TypeError, match="cannot encode Odd"):
        _whole(odd)
    with pytest.raises(TypeError, match="cannot encode Odd"):  # refused as before, by the usual path
        wm.encode(odd, shared=True)


def test_each_sample_is_encoded_once_for_every_frame_that_carries_it() -> None:
    calls: list[Any] = []
    cache = SampleText(lambda s: calls.append(s) or f"<{s.uav_id}>", per_generation=100)
    a, b = state(uav_id="uav-1"), state(uav_id="uav-2")
    for _ in range(10):  # ten clients' frames
        assert [cache.text(a), cache.text(b)] == ["<uav-1>", "<uav-2>"]
    assert calls == [a, b] and cache.encoded == 2


def test_memory_stays_within_two_generations_and_recent_samples_are_kept() -> None:
    cache = SampleText(lambda s: str(s.seq), per_generation=50)
    keep = state(seq=0)
    samples = [state(seq=i) for i in range(1, 400)]
    for s in samples:
        cache.text(s)
        cache.text(keep)  # used all the time: moved up, never forgotten
        assert len(cache) <= 100
    n = cache.encoded
    assert cache.text(keep) == "0" and cache.text(samples[-1]) == "399" and cache.encoded == n
    assert cache.text(samples[0]) == "1" and cache.encoded == n + 1  # long forgotten: encoded again


def test_an_id_reused_by_another_object_is_never_taken_for_the_first() -> None:
    cache = SampleText(lambda s: f"seq {s.seq}", per_generation=10)
    first = state(seq=1)
    key = id(first)
    cache.text(first)
    # an entry whose object is not the one asked about is a miss (as after the first was freed
    # and its address reused): simulate by planting a stranger under the new object's id
    second = state(seq=2)
    cache._new[id(second)] = (first, "seq 1")
    assert cache.text(second) == "seq 2"
    del first
    gc.collect()
    assert key in cache._new  # the first is held by the cache itself while remembered


def test_a_sample_that_does_not_encode_is_not_remembered() -> None:
    def boom(s: Any) -> str:
        raise TypeError("no")

    cache = SampleText(boom)
    with pytest.raises(TypeError):
        cache.text(state())
    assert len(cache) == 0
    with pytest.raises(ValueError, match="per_generation"):
        SampleText(str, per_generation=0)


def test_a_frame_at_once_gives_what_sample_by_sample_gives_across_generations() -> None:
    one = SampleText(lambda s: f"s{s.seq}", per_generation=7)
    many = SampleText(lambda s: f"s{s.seq}", per_generation=7)
    pool = [state(seq=i) for i in range(20)]
    frames = [[pool[(3 * f + k) % 20] for k in range(9)] + [{"d": f}] for f in range(30)]
    for frame in frames:  # the dict goes to ``other``; every generation turns over several times
        got = many.texts(frame, msgspec.Struct, lambda d: f"d{d['d']}")
        assert got == [one.text(x) for x in frame[:-1]] + [f"d{frame[-1]['d']}"]
        assert len(many) <= 14
    assert many.encoded == one.encoded


def test_a_frame_of_the_same_samples_is_joined_once_and_any_change_is_seen() -> None:
    frames = FrameText(size=2)
    a, b, c = state(seq=1), state(seq=2), state(seq=3)
    built: list[str] = []

    def build(tag: str) -> Callable[[], str]:
        return lambda: built.append(tag) or tag

    assert frames.text("m-1", [a, b], build("ab")) == "ab"
    assert frames.text("m-1", [a, b], build("again")) == "ab"  # another client, the same round
    assert frames.text("m-1", [b, a], build("ba")) == "ba"  # another order is another frame
    assert frames.text("m-2", [a, b], build("m2")) == "m2"  # another mission too
    assert frames.text("m-1", [a, c], build("ac")) == "ac"
    assert built == ["ab", "ba", "m2", "ac"] and frames.built == 4
    assert frames.text("m-1", [a, b], build("ab2")) == "ab2"  # fell out of the last two: built again
    with pytest.raises(ValueError, match="size"):
        FrameText(size=0)


def test_state_frames_of_mutable_samples_are_never_remembered() -> None:
    sample = {"uav_id": "uav-1", "x_m": 1.0}
    frame = wm.state_frame("m-1", [sample])
    assert '"x_m":1.0' in wm.encode(frame, shared=True)
    sample["x_m"] = 2.0  # a caller's dict changed under the same identity
    assert '"x_m":2.0' in wm.encode(frame, shared=True)
    frozen = wm.state_frame("m-1", [state(uav_id="uav-7"), state(uav_id="uav-8")])
    again = wm.state_frame("m-1", list(frozen["samples"]))
    assert wm.encode(frozen, shared=True) == _whole(frozen) == wm.encode(again, shared=True)
    n = wm._FRAMES.built
    assert wm.encode(again, shared=True) == _whole(frozen) and wm._FRAMES.built == n  # joined once
    assert wm.encode(again) == _whole(frozen) and wm._FRAMES.built == n  # one client: not remembered


def test_the_hub_remembers_state_texts_only_for_a_mission_two_clients_watch() -> None:
    async def main() -> None:
        hub = Hub(version="t", mission_exists=lambda m: m in ("m-1", "m-2"))
        socks = [FakeSocket() for _ in range(3)]
        tasks = [asyncio.create_task(hub.serve(s, "tester")) for s in socks]
        await _until(lambda: hub.stats()["clients"] == 3)
        for sock, mission in zip(socks, ["m-1", "m-1", "m-2"], strict=True):
            sock.send({"op": "subscribe", "mission_id": mission, "channels": ["state"], "max_rate_hz": 10})
        await _until(lambda: all("subscribed" in s.ops() for s in socks))
        encoded = wm._SAMPLES.encoded
        shared = [state(uav_id=f"uav-{i}", seq=50) for i in range(3)]
        alone = [state(uav_id=f"uav-{i}", seq=60) for i in range(3)]
        hub.publish_states("m-1", shared)
        hub.publish_states("m-2", alone)
        await _until(lambda: all("state" in s.ops() for s in socks))
        frames = [next(m for m in s.sent if m["op"] == "state") for s in socks]
        assert frames[0] == frames[1] and [x["seq"] for x in frames[0]["samples"]] == [50, 50, 50]
        assert [x["seq"] for x in frames[2]["samples"]] == [60, 60, 60]
        # the two clients' samples were encoded once for both; the lone client's not remembered at all
        assert wm._SAMPLES.encoded - encoded == 3
        for sock in socks:
            sock.incoming.put_nowait({"type": "websocket.disconnect", "code": 1000})
        await asyncio.wait_for(asyncio.gather(*tasks), 3.0)

    asyncio.run(asyncio.wait_for(main(), 20.0))
