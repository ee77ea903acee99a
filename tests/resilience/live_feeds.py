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

:class:`StallMeter` is the yardstick: a thread of the test process (which hosts the router and
both feeds) that sleeps ``period_s`` in a loop and keeps how much later than asked it woke. On a
loaded 2-core machine the process itself may not run for a second or more; a gap that long in
the feeds then says nothing about the store.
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

__all__ = ["BusFeed", "RelayFeed", "StallMeter", "max_gaps_s"]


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


class StallMeter:
    """The test process's own scheduling stalls (module docstring); use as a context manager."""

    def __init__(self, period_s: float = 0.01) -> None:
        self._period_s = period_s
        self._lock = threading.Lock()
        self._late: list[tuple[float, float]] = []  # (woke at, s later than asked)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall-meter", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            asked = time.monotonic() + self._period_s
            if self._stop.wait(self._period_s):
                return
            now = time.monotonic()
            with self._lock:
                self._late.append((now, now - asked))

    def max_stall_s(self, t0: float, t1: float) -> float:
        """The longest time the process did not run (beyond the period) between ``t0`` and ``t1``."""
        with self._lock:
            late = [d for t, d in self._late if t0 <= t <= t1]
        return round(max(late, default=0.0), 3)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def __enter__(self) -> StallMeter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
    the UAV id is read from the key, nothing is decoded. Use as a context manager.

    Its subscriber is a Zenoh FIFO channel drained by a thread every ``poll_s``, as the agent hosts
    drain theirs: Zenoh's delivery never waits for this process's GIL, so a loaded test process is
    not itself the slow consumer that holds up the router."""

    def __init__(self, endpoint: str, keys: Keys | None = None, *, poll_s: float = 0.005) -> None:
        super().__init__()
        self._keys = keys if keys is not None else Keys()
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._session = zenoh.open(build_config(mode="client", connect=[endpoint]))
        self._sub = self._session.declare_subscriber(self._keys.all_uav_states, zenoh.handlers.FifoChannel(100_000))
        self._thread = threading.Thread(target=self._drain, name="bus-feed", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._stop.wait(self._poll_s):
            ids = []
            while (sample := self._sub.try_recv()) is not None:
                ids.append(str(sample.key_expr).split("/")[-2])
            if ids:
                self.note(ids)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self._session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> BusFeed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
