"""Simulated target: a constant-velocity track published on ``{prefix}/target/{id}/state``.

Position at mission time t: ``p0 + v t`` (ENU m, m/s) on the mission clock (t0_ns, time_scale)
of DESIGN §7, published at a fixed mission-time rate with congestion control BLOCK, at priority
:data:`protocol.zenoh_config.TARGET_STATE_PRIORITY` (not the UAV states' ``DATA``: docs/wire.md §5).
"""

from __future__ import annotations

import math
import threading
import time

import zenoh

from protocol import ENCODING, Keys, TargetState, encode
from protocol.clock import check_time_scale
from protocol.zenoh_config import TARGET_STATE_PRIORITY
from sim_core.kinematics import track_position

__all__ = ["TargetSimulator"]


class TargetSimulator:
    """Publishes one target track until :meth:`stop`."""

    def __init__(
        self,
        session: zenoh.Session,
        target_id: str,
        *,
        position_m: tuple[float, float],
        velocity_mps: tuple[float, float],
        t0_ns: int,
        time_scale: float = 1.0,
        rate_hz: float = 10.0,
        keys: Keys | None = None,
    ) -> None:
        for name, val in (("position", position_m), ("velocity", velocity_mps)):
            if not all(math.isfinite(c) for c in val):
                raise ValueError(f"{name} must be finite, got {val}")
        check_time_scale(time_scale)
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 1000):
            raise ValueError(f"rate_hz must be in (0, 1000], got {rate_hz}")
        self.session = session
        self.keys = keys or Keys()
        self.key = self.keys.target_state(target_id)
        self.target_id = target_id
        self.p0, self.v = position_m, velocity_mps
        self.t0_ns, self.time_scale, self.period_s = t0_ns, time_scale, 1.0 / rate_hz
        self.seq = 0
        self._stop = threading.Event()

    def state_at(self, t_s: float, now_ns: int) -> TargetState:
        """The track at mission time ``t_s`` (CONTROL_SPEC §2, :func:`sim_core.kinematics.track_position`)."""
        x_m, y_m = track_position(t_s, position_m=self.p0, velocity_mps=self.v)
        return TargetState(
            target_id=self.target_id,
            seq=self.seq,
            t_s=t_s,
            stamp_ns=now_ns,
            x_m=float(x_m),
            y_m=float(y_m),
            vx_mps=self.v[0],
            vy_mps=self.v[1],
        )

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> None:
        """Publish on the mission-time grid k * period until stopped."""
        k = None
        while not self._stop.is_set():
            now = time.time_ns()
            t = (now - self.t0_ns) * 1e-9 * self.time_scale
            kk = math.floor(t / self.period_s)
            if k is None or kk > k:
                k = kk
                self.session.put(
                    self.key,
                    encode(self.state_at(t, now)),
                    encoding=ENCODING,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=TARGET_STATE_PRIORITY,
                )
                self.seq += 1
            next_t = (k + 1) * self.period_s
            wait = (next_t - t) / self.time_scale
            self._stop.wait(max(0.0, min(wait, 0.5)))
