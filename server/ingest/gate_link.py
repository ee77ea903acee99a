"""The plausibility gate across the station/storage-worker boundary: judged once, in the worker (issue 15).

With storage in its own process (:mod:`server.ingest.worker`) every state the station sees comes
through the worker, which judges it anyway before storing it. So the worker judges each state once,
with the limits of its mission, and relays only what it admitted; the station does not judge again
(it did, and the gate then cost twice its share of the station's CPU per state, bench/trust.py):

* the station sends the limits of the missions it follows, as one JSON line on the worker's stdin
  whenever they change (and again to a restarted worker): :func:`limits_line`, parsed by
  :func:`parse_limits_line` (a bad line is refused with its reason; the worker keeps its limits);
* the worker's report lines carry ``quarantined_uavs`` — per UAV, the states quarantined since the
  last report and the kind of the last one (at most :data:`MAX_NOTES` UAVs a line) — and its
  ``quarantined_{kind}`` counters; :class:`WorkerGate` is the station's view of that gate: the same
  interface as :class:`~server.ingest.states.StateGate` (``admit`` passes states through, they are
  judged already; ``follow``, ``take_quarantined``, ``counts``).
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Final, Protocol

from protocol import UavState
from protocol.mission import MissionSpec
from protocol.plausible import KINDS, ImplausibleKind, PlausibilityLimits
from server.ingest.states import Followed, StateGate, followed_limits

__all__ = ["MAX_NOTES", "WorkerGate", "limits_line", "merge_notes", "parse_limits_line", "parse_notes"]

MAX_NOTES: Final = 10_000
"""UAVs named in one report's ``quarantined_uavs`` at most (the counters count every state)."""

_FIELDS: Final = ("speed_max_mps", "turn_rate_max_radps", "time_scale")


def limits_line(by_mission: Mapping[str, PlausibilityLimits]) -> bytes:
    """The stdin line telling the worker these missions' limits (every other state: the fleet's)."""
    body = {mid: {f: getattr(lim, f) for f in _FIELDS} for mid, lim in by_mission.items()}
    return json.dumps({"limits": body}, allow_nan=False).encode() + b"\n"


def parse_limits_line(raw: bytes | str) -> dict[str, PlausibilityLimits]:
    """The limits in a :func:`limits_line`; ValueError (with the reason) for anything else."""
    try:
        msg = json.loads(raw)
    except ValueError as e:
        raise ValueError(f"not JSON: {e}") from None
    if not isinstance(msg, dict) or set(msg) != {"limits"} or not isinstance(msg["limits"], dict):
        raise ValueError('expected {"limits": {mission_id: {...}}}')
    out = {}
    for mid, f in msg["limits"].items():
        if not isinstance(f, dict) or set(f) != set(_FIELDS):
            raise ValueError(f"mission {mid!r}: expected exactly {', '.join(_FIELDS)}")
        nums = {k: f[k] for k in _FIELDS if f[k] is not None}
        for k, v in nums.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"mission {mid!r}: {k} must be a finite number, got {v!r}")
        out[mid] = PlausibilityLimits(**nums)  # its own checks: positive, time scale in range
    return out


def parse_notes(value: Any) -> dict[str, tuple[int, ImplausibleKind]]:
    """A report's ``quarantined_uavs`` (``{uav: [count, kind]}``); entries that are not that are skipped."""
    out: dict[str, tuple[int, ImplausibleKind]] = {}
    if not isinstance(value, dict):
        return out
    for uav, note in value.items():
        if (
            isinstance(uav, str) and isinstance(note, list) and len(note) == 2
            and isinstance(note[0], int) and not isinstance(note[0], bool) and note[0] > 0 and note[1] in KINDS
        ):  # fmt: skip
            out[uav] = (note[0], note[1])
    return out


def merge_notes(into: dict[str, tuple[int, ImplausibleKind]], notes: Mapping[str, tuple[int, ImplausibleKind]]) -> None:
    """Add ``notes`` to ``into``: counts summed, the later kind kept."""
    for uav, (n, kind) in notes.items():
        before = into.get(uav)
        into[uav] = ((before[0] if before is not None else 0) + n, kind)


class JudgingWorker(Protocol):
    """What :class:`WorkerGate` needs of :class:`~server.ingest.storage_process.StorageProcess`."""

    def set_limits(self, by_mission: Mapping[str, PlausibilityLimits]) -> None: ...
    def take_quarantined(self) -> dict[str, tuple[int, ImplausibleKind]]: ...
    def counters(self) -> dict[str, float]: ...


class WorkerGate:
    """The station's view of the gate its storage worker runs (module docstring); thread-safe."""

    def __init__(self, worker: JudgingWorker, local: StateGate | None = None) -> None:
        self._worker = worker
        self.local = local if local is not None else StateGate()
        """Judges what the station hears itself, not through the worker (restart recovery, briefly)."""
        self._lock = threading.Lock()
        self._followed: Followed = {}

    def admit(self, states: Sequence[UavState]) -> Sequence[UavState]:
        """``states`` as they are: the worker relayed only what it admitted."""
        return states

    def follow(self, missions: Iterable[tuple[str, MissionSpec, float]]) -> None:
        """As :meth:`StateGate.follow <server.ingest.states.StateGate.follow>`: the worker is told when
        the limits change (a new mission, spec or time scale; one gone)."""
        with self._lock:
            self._followed, changed = followed_limits(self._followed, missions)
            now = self._followed
        if changed:
            self._worker.set_limits({k: v[2] for k, v in now.items()})
        self.local.follow((mid, spec, scale) for mid, (spec, scale, _) in now.items())

    def take_quarantined(self) -> dict[str, tuple[int, ImplausibleKind]]:
        """Per UAV, the states the worker quarantined since the last call and the kind of the last one."""
        notes = self._worker.take_quarantined()
        merge_notes(notes, self.local.take_quarantined())
        return notes

    def counts(self) -> dict[str, int]:
        """Quarantined states by kind (summed over worker restarts), and ``restarts`` followed."""
        c, mine = self._worker.counters(), self.local.counts()
        return {
            **{k: int(c.get(f"quarantined_{k}", 0)) + mine[k] for k in KINDS},
            "restarts": int(c.get("plausible_restarts", 0)) + mine["restarts"],
        }
