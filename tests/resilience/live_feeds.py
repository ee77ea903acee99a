"""What the fleet hears while the store is down (issue 13): the two live paths of a storage worker's states.

* :class:`RelayFeed`: the station's live feed, the worker's relay pipe (``--relay-fd``, read with
  :func:`server.ingest.relay.read_frames` exactly as :class:`server.ingest.source.RelayedIngest`
  reads it), each state's receipt time kept per UAV.
* :class:`BusFeed`: a neighbour's feed, a Zenoh session of its own subscribed to every UAV state
  through the same router (as an agent host hears its neighbours, or the station in-process).
  A storage worker that held Zenoh's delivery would stall it: the router forwards a sender's
  messages one after the other, so a consumer that does not read holds up every other one.

Both give :meth:`max_gap_s` per UAV over a window (s of monotonic time, the window's edges
counted: a UAV silent since before the window has a gap from its last state), the figure the
station's registry judges by (``stale`` after ``STALE_AFTER_S`` without a state).
"""

from __future__ import annotations

import bisect
import itertools
import os
import threading
import time
from collections.abc import Sequence
from typing import BinaryIO

import zenoh

from protocol import Keys, UavState
from protocol.zenoh_config import build_config
from server.ingest.relay import RelayError, read_frames

__all__ = ["BusFeed", "RelayFeed", "max_gaps_s"]


def max_gaps_s(heard: dict[str, list[float]], uavs: Sequence[str], t0: float, t1: float) -> dict[str, float]:
    """Per UAV, the longest time in ``[t0, t1]`` without a receipt (``heard``: sorted receipt times)."""
    out: dict[str, float] = {}
    for u in uavs:
        times = heard.get(u, [])
        i = bisect.bisect_left(times, t0)
        prev = times[i - 1] if i > 0 else t0
        inside = times[i : bisect.bisect_right(times, t1)]
        points = [prev, *inside, t1]
        out[u] = round(max(b - a for a, b in itertools.pairwise(points)), 3)
    return out


class _Heard:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.times: dict[str, list[float]] = {}

    def note(self, uav_ids: Sequence[str]) -> None:
        now = time.monotonic()
        with self.lock:
            for u in uav_ids:
                self.times.setdefault(u, []).append(now)

    def max_gap_s(self, uavs: Sequence[str], t0: float, t1: float) -> dict[str, float]:
        with self.lock:
            heard = {u: list(ts) for u, ts in self.times.items()}
        return max_gaps_s(heard, uavs, t0, t1)

    def count(self, t0: float, t1: float) -> int:
        """States heard in ``[t0, t1]``, every UAV."""
        with self.lock:
            return sum(bisect.bisect_right(ts, t1) - bisect.bisect_left(ts, t0) for ts in self.times.values())


class RelayFeed(_Heard):
    """The read end of a worker's relay pipe (module docstring): :attr:`write_fd` goes to the
    worker (``pass_fds``, ``--relay-fd``); call :meth:`start` once the worker holds it."""

    def __init__(self) -> None:
        super().__init__()
        self._read_fd, self.write_fd = os.pipe()
        self.error: str | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Close this process's write end (the worker's exit then ends the reading) and read on a thread."""
        os.close(self.write_fd)
        stream = os.fdopen(self._read_fd, "rb", buffering=2**20)
        self._thread = threading.Thread(target=self._read, args=(stream,), name="relay-feed", daemon=True)
        self._thread.start()

    def _read(self, stream: BinaryIO) -> None:
        def deliver(states: list[UavState]) -> None:
            self.note([s.uav_id for s in states])

        with stream:
            try:
                read_frames(stream, deliver)
            except RelayError as e:
                self.error = str(e)

    def join(self, timeout_s: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)


class BusFeed(_Heard):
    """A client session of ``endpoint`` subscribed to ``{prefix}/uav/*/state`` (module docstring);
    the UAV id is read from the key, nothing is decoded. Use as a context manager."""

    def __init__(self, endpoint: str, keys: Keys | None = None) -> None:
        super().__init__()
        self._keys = keys if keys is not None else Keys()
        self._session = zenoh.open(build_config(mode="client", connect=[endpoint]))
        self._sub = self._session.declare_subscriber(self._keys.all_uav_states, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) >= 2:
            self.note([parts[-2]])

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self._session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> BusFeed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
