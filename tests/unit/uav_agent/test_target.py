"""The simulated target (uav_agent.target) and the swarm check their inputs with protocol's one home
and move the target along sim_core's one track (CONTROL_SPEC §2, DESIGN §7); the target publishes
through a real router on loopback at its own priority (docs/wire.md §5)."""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import pytest
import zenoh

from protocol import Keys
from protocol.presets import load_preset
from protocol.zenoh_config import TARGET_STATE_PRIORITY, build_config, free_loopback_port, open_router
from uav_agent.swarm import Swarm
from uav_agent.target import TargetSimulator


def _target(**kw: Any) -> TargetSimulator:
    args: dict[str, Any] = {"position_m": (100.0, -50.0), "velocity_mps": (3.0, 0.5), "t0_ns": 0} | kw
    return TargetSimulator(None, "target-1", **args)  # type: ignore[arg-type]  # state_at never publishes


def test_state_at_is_the_constant_velocity_track() -> None:
    s = _target().state_at(12.5, 7)
    assert (s.x_m, s.y_m, s.vx_mps, s.vy_mps) == (100.0 + 3.0 * 12.5, -50.0 + 0.5 * 12.5, 3.0, 0.5)
    assert (s.t_s, s.stamp_ns, s.target_id) == (12.5, 7, "target-1")
    assert type(s.x_m) is float and type(s.y_m) is float


def test_time_scale_out_of_range_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"^time_scale must be in \(0, 1000\], got 0.0$"):
        _target(time_scale=0.0)
    with pytest.raises(ValueError, match=r"^--time-scale must be in \(0, 1000\], got 2000.0$"):
        Swarm(load_preset("paper-4uav-ring"), time_scale=2000.0)
    with pytest.raises(ValueError, match=r"^--time-scale must be in \(0, 1000\], got nan$"):
        Swarm(load_preset("paper-4uav-ring"), time_scale=float("nan"))


def test_target_states_arrive_blocking_at_their_own_priority_not_the_uav_states() -> None:
    """docs/wire.md §5: a router queues each priority toward a consumer apart, so a target state
    waiting on a cut-off host does not hold up the UAV states (``DATA``) queued to it."""
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with (
        open_router(port),
        zenoh.open(build_config(mode="client", connect=[endpoint])) as reader,
        zenoh.open(build_config(mode="client", connect=[endpoint])) as writer,
    ):
        got: queue.Queue[zenoh.Sample] = queue.Queue()
        reader.declare_subscriber(Keys().target_state("target-1"), got.put)  # undeclared by the session's close
        sim = TargetSimulator(writer, "target-1", position_m=(0.0, 0.0), velocity_mps=(1.0, 0.0), t0_ns=time.time_ns())
        loop = threading.Thread(target=sim.run, daemon=True)
        loop.start()
        try:
            sample = got.get(timeout=20)  # generous: a loaded machine
        finally:
            sim.stop()
            loop.join(timeout=10)
        assert sample.priority == TARGET_STATE_PRIORITY
        assert sample.congestion_control == zenoh.CongestionControl.BLOCK
