"""The targets' measured tracks (server.live.targets) on the Bus (on_target_state) and in the live metrics."""

from __future__ import annotations

import math

from protocol import TargetState
from protocol.presets import load_preset
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.live.targets import TargetTracks
from server.services.live import LiveMetrics


def _target(seq: int, t_s: float, x_m: float, y_m: float = 0.0, target_id: str = "target-1") -> TargetState:
    return TargetState(target_id=target_id, seq=seq, t_s=t_s, stamp_ns=1_700_000_000_000_000_000 + seq,
                       x_m=x_m, y_m=y_m, vx_mps=5.0, vy_mps=0.0)  # fmt: skip


def test_the_newest_state_per_target_is_kept_and_a_restarted_target_replaces_its_track() -> None:
    now = [10.0]
    tracks = TargetTracks(clock=lambda: now[0])
    bus = InMemoryBus()
    reg = bus.on_target_state(tracks.note)
    bus.inject_target_state(_target(5, 0.5, 2.5))
    bus.inject_target_state(_target(4, 0.4, 2.0))  # older: ignored
    bus.inject_target_state(_target(0, 0.0, 0.0, target_id="target-2"))
    held = tracks.newest("target-1")
    assert held is not None and (held.seq, held.x_m) == (5, 2.5)
    assert len(tracks) == 2 and tracks.newest("nobody") is None
    bus.inject_target_state(_target(0, 0.0, -7.0))  # the target process restarted: seq 0 again
    held = tracks.newest("target-1")
    assert held is not None and held.x_m == -7.0
    reg.cancel()
    bus.inject_target_state(_target(1, 0.1, 99.0))
    assert tracks.newest("target-1").x_m == -7.0  # type: ignore[union-attr]


def test_measured_is_reported_beside_the_nominal_track() -> None:
    now = [100.0]
    tracks = TargetTracks(clock=lambda: now[0])
    spec = load_preset("paper-2uav-moving")  # target at (0, 0) moving at (5, 0) m/s
    assert tracks.measured("target-1", spec) is None
    tracks.note(_target(3, 10.0, 53.0, 4.0))  # nominal at t = 10 s: (50, 0)
    now[0] = 100.75
    m = tracks.measured("target-1", spec)
    assert m is not None
    assert (m["x_m"], m["y_m"], m["t_s"], m["seq"]) == (53.0, 4.0, 10.0, 3)
    assert (m["nominal_x_m"], m["nominal_y_m"]) == (50.0, 0.0)
    assert math.isclose(m["offset_m"], 5.0)
    assert math.isclose(m["age_s"], 0.75)


def test_live_metrics_carry_the_mission_targets_measured_state() -> None:
    clock = ManualClock()
    bus = InMemoryBus()
    registry = FleetRegistry(clock=clock)
    manager = FormationManager(bus, registry, clock=clock, sleep=lambda _s: None)
    tracks = TargetTracks(clock=lambda: 0.0)
    published: list[tuple[str, dict[str, object]]] = []
    live = LiveMetrics(manager, registry, separation_horizontal_m=50.0, separation_vertical_m=30.0,
                       publish=lambda mid, p: published.append((mid, dict(p))), targets=tracks)  # fmt: skip
    manager.create(load_preset("paper-2uav-moving"), "m1")
    manager.start("m1", clock.wall_ns(), time_scale=1.0, lead_s=1.0)
    live.update(clock.wall_ns())
    assert live.of("m1") is not None and live.of("m1")["target"] is None  # type: ignore[index]
    tracks.note(_target(1, 2.0, 11.0, 1.0))
    tracks.note(_target(1, 2.0, 500.0, target_id="target-9"))  # another target: not this mission's
    live.update(clock.wall_ns())
    target = live.of("m1")["target"]  # type: ignore[index]
    assert target["target_id"] == "target-1" and target["x_m"] == 11.0  # type: ignore[index]
    assert (target["nominal_x_m"], target["nominal_y_m"]) == (10.0, 0.0)  # type: ignore[index]
    assert published[-1][0] == "m1" and published[-1][1]["target"] == target
