"""server.ingest.relay over a real pipe: newest state per UAV, frames decoded and validated, broken
streams refused."""

from __future__ import annotations

import io
import os
import struct
import threading
import time

import msgspec
import pytest

from protocol import UavState
from server.ingest.relay import MAX_FRAME_BYTES, RelayError, RelaySender, read_frames
from tests.unit.server.conftest import StateFactory


def _read_all(fd: int) -> tuple[list[list[UavState]], list[BaseException]]:
    frames: list[list[UavState]] = []
    errors: list[BaseException] = []
    with os.fdopen(fd, "rb") as stream:
        try:
            read_frames(stream, frames.append)
        except RelayError as e:
            errors.append(e)
    return frames, errors


def test_states_arrive_coalesced_to_the_newest_per_uav_in_order(make_state: StateFactory) -> None:
    r, w = os.pipe()
    out: list[tuple[list[list[UavState]], list[BaseException]]] = []
    reader = threading.Thread(target=lambda: out.append(_read_all(r)))
    reader.start()
    sender = RelaySender(w, period_s=0.05)
    sender.put([make_state("uav-1", seq=s) for s in range(100)] + [make_state("uav-2", seq=0)])
    time.sleep(0.2)
    sender.put([make_state("uav-1", seq=100), make_state("uav-3", seq=7)])
    sender.close()  # sends what is pending, closes the pipe: the reader sees the end
    reader.join(10)
    ((frames, errors),) = out
    assert errors == []
    got = [[(s.uav_id, s.seq) for s in f] for f in frames]
    assert got == [[("uav-1", 99), ("uav-2", 0)], [("uav-1", 100), ("uav-3", 7)]]
    assert (sender.frames, sender.states, sender.coalesced) == (2, 4, 99)
    assert frames[0][0] == make_state("uav-1", seq=99, t_s=frames[0][0].t_s, stamp_ns=frames[0][0].stamp_ns)


def test_a_broken_pipe_stops_the_sender_quietly(make_state: StateFactory) -> None:
    r, w = os.pipe()
    os.close(r)
    sender = RelaySender(w, period_s=0.01)
    sender.put([make_state("uav-1")])
    deadline = time.monotonic() + 5
    while not sender.broken and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sender.broken
    sender.put([make_state("uav-1")])  # still never blocks nor raises
    sender.close()


def _frame(body: bytes) -> bytes:
    return struct.pack("<I", len(body)) + body


@pytest.mark.parametrize(
    ("stream", "reason"),
    [
        (_frame(b"\x91\x01"), "undecodable relay frame"),  # [1]: not a state
        (_frame(msgspec.msgpack.encode([{"kind": "uav_state", "v": 1, "uav_id": "bad id!"}])), "undecodable"),
        (struct.pack("<I", MAX_FRAME_BYTES + 1), "limit"),
        (struct.pack("<I", 100) + b"\x90", "ended inside a frame"),
        (b"\x01\x00", "ended inside a frame"),
    ],
    ids=["not-states", "invalid-state", "too-long", "truncated-body", "truncated-header"],
)
def test_a_broken_stream_is_refused_with_the_reason(stream: bytes, reason: str) -> None:
    frames: list[list[UavState]] = []
    with pytest.raises(RelayError, match=reason):
        read_frames(io.BytesIO(stream), frames.append)
    assert frames == []


def test_an_empty_frame_and_the_end_of_the_stream(make_state: StateFactory) -> None:
    good = msgspec.msgpack.encode([make_state("uav-9", seq=3)])
    frames: list[list[UavState]] = []
    assert read_frames(io.BytesIO(_frame(msgspec.msgpack.encode([])) + _frame(good)), frames.append) == 2
    assert [[s.seq for s in f] for f in frames] == [[], [3]]


def test_bad_period_is_refused() -> None:
    with pytest.raises(ValueError, match="period_s"):
        RelaySender(1, period_s=0.0)
