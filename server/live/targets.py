"""The targets' measured tracks: the newest :class:`~protocol.TargetState` per target (docs/api.md "Live metrics").

The station registers :meth:`TargetTracks.note` with :meth:`server.bus.base.Bus.on_target_state`
(every state a target publishes on ``{prefix}/target/{target_id}/state``, on a bus thread);
:class:`server.services.live.LiveMetrics` reads :meth:`TargetTracks.measured` for each running
mission's target and puts it, beside the nominal track of the spec (CONTROL_SPEC §2:
``p_T(t) = position_m + velocity_mps * t``), into the live metrics as ``target``. The live
metrics themselves still use the nominal track (the UAVs' own control law does).

Units: ENU metres, m/s, mission seconds ``t_s``; ``age_s`` is wall seconds since the state arrived
(monotonic clock). Thread-safe.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from protocol import TargetState
from protocol.mission import MissionSpec
from sim_core.kinematics import track_position

__all__ = ["TargetTracks"]


class TargetTracks:
    """The newest measured state per target id (module docstring). ``clock``: monotonic seconds."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._newest: dict[str, tuple[TargetState, float]] = {}

    def note(self, state: TargetState) -> None:
        """Keep ``state`` if it is the newest of its target (by ``t_s``, then ``seq``); a restarted
        target (``seq`` back at 0) replaces the old track."""
        now = self._clock()
        with self._lock:
            held = self._newest.get(state.target_id)
            if held is not None:
                old = held[0]
                restarted = state.seq < old.seq and state.seq == 0
                if not restarted and (state.t_s, state.seq) <= (old.t_s, old.seq):
                    return
            self._newest[state.target_id] = (state, now)

    def newest(self, target_id: str) -> TargetState | None:
        """The newest measured state of ``target_id``, or None when it was never heard."""
        with self._lock:
            held = self._newest.get(target_id)
        return held[0] if held is not None else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._newest)

    def measured(self, target_id: str, spec: MissionSpec) -> dict[str, Any] | None:
        """The JSON of ``target_id``'s measured state with the spec's nominal position at the same
        ``t_s`` and their distance ``offset_m``; None when the target was never heard."""
        with self._lock:
            held = self._newest.get(target_id)
        if held is None:
            return None
        st, arrived = held
        nx, ny = track_position(st.t_s, position_m=spec.target.position_m, velocity_mps=spec.target.velocity_mps)
        nxf, nyf = float(nx), float(ny)
        return {
            "target_id": st.target_id,
            "seq": st.seq,
            "t_s": st.t_s,
            "stamp_ns": st.stamp_ns,
            "x_m": st.x_m,
            "y_m": st.y_m,
            "vx_mps": st.vx_mps,
            "vy_mps": st.vy_mps,
            "age_s": max(0.0, self._clock() - arrived),
            "nominal_x_m": nxf,
            "nominal_y_m": nyf,
            "offset_m": float(((st.x_m - nxf) ** 2 + (st.y_m - nyf) ** 2) ** 0.5),
        }
