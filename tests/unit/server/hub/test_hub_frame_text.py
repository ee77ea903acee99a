"""A state frame's JSON text is encoded once for every client that sends it (server.hub.frame_text):
the text is what encoding the whole frame gives, memory stays within a few frames, a frame is
remembered only when its samples are frozen, and an object is never taken for another that had its id."""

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
from server.hub.frame_text import FrameText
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


def test_the_hub_remembers_state_frames_only_for_a_mission_two_clients_watch() -> None:
    async def main() -> None:
        hub = Hub(version="t", mission_exists=lambda m: m in ("m-1", "m-2"))
        socks = [FakeSocket() for _ in range(3)]
        tasks = [asyncio.create_task(hub.serve(s, "tester")) for s in socks]
        await _until(lambda: hub.stats()["clients"] == 3)
        for sock, mission in zip(socks, ["m-1", "m-1", "m-2"], strict=True):
            sock.send({"op": "subscribe", "mission_id": mission, "channels": ["state"], "max_rate_hz": 10})
        await _until(lambda: all("subscribed" in s.ops() for s in socks))
        built = wm._FRAMES.built
        shared = [state(uav_id=f"uav-{i}", seq=50) for i in range(3)]
        alone = [state(uav_id=f"uav-{i}", seq=60) for i in range(3)]
        hub.publish_states("m-1", shared)
        hub.publish_states("m-2", alone)
        await _until(lambda: all("state" in s.ops() for s in socks))
        frames = [next(m for m in s.sent if m["op"] == "state") for s in socks]
        assert frames[0] == frames[1] and [x["seq"] for x in frames[0]["samples"]] == [50, 50, 50]
        assert [x["seq"] for x in frames[2]["samples"]] == [60, 60, 60]
        # the two clients' frame was encoded once for both, the lone client's without FrameText
        assert wm._FRAMES.built - built == 1
        for sock in socks:
            sock.incoming.put_nowait({"type": "websocket.disconnect", "code": 1000})
        await asyncio.wait_for(asyncio.gather(*tasks), 3.0)

    asyncio.run(asyncio.wait_for(main(), 20.0))


def test_equal_samples_that_are_other_objects_are_encoded_again() -> None:
    frames = FrameText(size=4)
    a = state(uav_id="uav-1", x_m=0.0)
    twin = state(uav_id="uav-1", x_m=-0.0)  # equal as numbers, not as text
    assert a == twin and a is not twin
    assert frames.text("m-1", [a], lambda: "plus") == "plus"
    assert frames.text("m-1", [twin], lambda: "minus") == "minus"
    assert frames.text("m-1", [a, twin], lambda: "both") == "both"  # a longer frame with the same start
    assert frames.built == 3


def test_only_frames_remember_accepts_are_kept_and_they_hold_their_samples() -> None:
    frames = FrameText(size=3, remember=lambda samples: all(s.seq > 0 for s in samples))
    kept, skipped = [state(seq=1)], [state(seq=0)]
    assert frames.text("m-1", skipped, lambda: "zero") == "zero"
    assert frames.text("m-1", skipped, lambda: "zero again") == "zero again"  # not remembered
    assert frames.text("m-1", kept, lambda: "one") == "one"
    key = id(kept[0])
    del kept
    gc.collect()
    # the remembered frame holds its sample: its id cannot be reused by another object meanwhile
    assert any(id(s) == key for _, held, _ in frames._frames for s in held)
    for i in range(2, 10):
        frames.text("m-1", [state(seq=i)], lambda: "n")
    assert len(frames._frames) == 3  # bounded


def test_a_frame_that_does_not_build_is_not_remembered() -> None:
    frames = FrameText()
    sample = state()

    def boom() -> str:
        raise TypeError("no")

    with pytest.raises(TypeError):
        frames.text("m-1", [sample], boom)
    assert frames.text("m-1", [sample], lambda: "ok") == "ok" and frames.built == 1
