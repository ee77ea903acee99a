"""States relayed from the storage worker to the ground station over a pipe: one decode per sample (DESIGN §6, §9).

With storage in its own process (:mod:`server.ingest.worker`), the worker is the one subscriber
that receives and decodes every state sample of the fleet. The ground station needs far less —
the newest state of each UAV, a few times per 100 ms, for the fleet registry, the live monitors
and the WebSocket fan-out — so instead of subscribing to every sample again (a Python object,
a JSON parse and two callbacks per sample in the API's interpreter: ~25 µs each, the largest
cost of the station at 20-40 k samples/s) it reads them from the worker:

* :class:`RelaySender` (worker): the drain thread :meth:`~RelaySender.put`\\ s every decoded batch;
  states are coalesced to the newest per UAV, and a sender thread writes them every
  ``period_s`` (10 ms) as one frame. When the station reads slowly the sender blocks on the
  pipe, never the drain thread: storage is not slowed by the relay, and what waits is at most
  one state per UAV.
* :func:`read_frames` (station): reads frames until end of file and hands each decoded batch to
  a callback.

Frame: a 4-byte little-endian length, then a MessagePack array of ``uav_state`` maps
(msgspec's encoding of :class:`protocol.UavState`, validated again when decoded, the deferred
patterns of its ids included, :mod:`protocol.constraints`: the pipe is a boundary too). A frame
longer than :data:`MAX_FRAME_BYTES`, or one that does not decode, ends the reading
(:class:`RelayError`): the framing can no longer be trusted.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import struct
import threading
from collections.abc import Callable, Iterable
from typing import BinaryIO, Final

import msgspec

from protocol import UavState
from protocol.constraints import deferred_check_for

__all__ = ["MAX_FRAME_BYTES", "RelayError", "RelaySender", "read_frames", "widen_pipe"]

_HEADER: Final = struct.Struct("<I")
MAX_FRAME_BYTES: Final = 256 * 2**20
"""A frame holds at most one state per UAV (~300 bytes each): 256 MiB is far beyond any fleet."""
_PIPE_BYTES: Final = 2**20
"""Pipe capacity asked for (Linux F_SETPIPE_SZ; the default 64 KiB holds a frame of ~200 UAVs)."""

_ENCODER: Final = msgspec.msgpack.Encoder()
_DECODER: Final = msgspec.msgpack.Decoder(list[UavState])
_DEFERRED: Final = deferred_check_for(UavState)


class RelayError(Exception):
    """The relay stream is broken (a bad length or an undecodable frame)."""


def widen_pipe(fd: int) -> None:
    """Ask for a 1 MiB pipe buffer on ``fd`` (Linux; silently left as it is elsewhere)."""
    setsz = getattr(fcntl, "F_SETPIPE_SZ", None)
    if setsz is not None:
        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, setsz, _PIPE_BYTES)


class RelaySender:
    """Coalesce states to the newest per UAV and write them to ``fd`` every ``period_s`` (module docstring).

    The sender thread starts at once; :meth:`close` writes what is pending and closes ``fd``. A
    broken pipe (the station is gone) stops the sender quietly; :attr:`broken` tells.
    """

    def __init__(self, fd: int, *, period_s: float = 0.01) -> None:
        if not 0.001 <= period_s <= 1.0:
            raise ValueError(f"period_s must be in [0.001, 1], got {period_s}")
        self._fd = fd
        self._period_s = period_s
        self._lock = threading.Lock()
        self._pending: dict[str, UavState] = {}
        self._stop = threading.Event()
        self.frames = 0
        """Frames written."""
        self.states = 0
        """States written (after coalescing)."""
        self.coalesced = 0
        """States replaced by a newer one of the same UAV before they were sent."""
        self.broken = False
        widen_pipe(fd)
        self._thread = threading.Thread(target=self._run, name="skyring-state-relay", daemon=True)
        self._thread.start()

    def put(self, states: Iterable[UavState]) -> None:
        """Queue decoded states (any thread; never blocks on the pipe)."""
        with self._lock:
            pending = self._pending
            before = len(pending)
            n = 0
            for state in states:
                pending[state.uav_id] = state
                n += 1
            self.coalesced += n - (len(pending) - before)

    def close(self, timeout_s: float = 5.0) -> None:
        """Send what is pending, stop the thread, close the pipe (idempotent)."""
        self._stop.set()
        self._thread.join(timeout_s)
        with contextlib.suppress(OSError):
            os.close(self._fd)

    def _run(self) -> None:
        while True:
            stopping = self._stop.wait(self._period_s)
            with self._lock:
                batch, self._pending = self._pending, {}
            if batch and not self.broken:
                try:
                    self._write(list(batch.values()))
                except OSError:  # BrokenPipeError: the station is gone; the worker stops with it
                    self.broken = True
            if stopping:
                return

    def _write(self, batch: list[UavState]) -> None:
        body = _ENCODER.encode(batch)
        view = memoryview(_HEADER.pack(len(body)) + body)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self.frames += 1
        self.states += len(batch)


def _read_exact(stream: BinaryIO, n: int) -> bytes | None:
    """``n`` bytes, or None at end of file before the first; RelayError at end of file inside."""
    data = stream.read(n)
    if not data:
        return None
    while len(data) < n:
        more = stream.read(n - len(data))
        if not more:
            raise RelayError(f"relay stream ended inside a frame ({len(data)} of {n} bytes)")
        data += more
    return data


def read_frames(stream: BinaryIO, on_states: Callable[[list[UavState]], None]) -> int:
    """Read frames from ``stream`` until end of file, calling ``on_states`` with each; the frames read.

    Raises :class:`RelayError` on a broken stream; exceptions of ``on_states`` propagate."""
    frames = 0
    while True:
        header = _read_exact(stream, _HEADER.size)
        if header is None:
            return frames
        (size,) = _HEADER.unpack(header)
        if size > MAX_FRAME_BYTES:
            raise RelayError(f"relay frame of {size} bytes > limit {MAX_FRAME_BYTES}")
        body = _read_exact(stream, size) if size else b""
        if body is None:
            raise RelayError("relay stream ended after a frame header")
        try:
            states = _DECODER.decode(body)
        except (msgspec.ValidationError, msgspec.DecodeError) as e:
            raise RelayError(f"undecodable relay frame: {e}") from None
        if _DEFERRED is not None:
            for state in states:
                if (bad := _DEFERRED(state)) is not None:
                    raise RelayError(f"undecodable relay frame: {bad}")
        frames += 1
        on_states(states)
