"""Fixtures for the ground-station unit tests: a manual clock, an in-memory bus, state factories."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from protocol import UavState
from server.bus.memory_bus import InMemoryBus
from server.clock import ManualClock
from server.fleet.registry import FleetRegistry
from server.store import TelemetryWriter, make_engine, upgrade

StateFactory = Callable[..., UavState]


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def bus() -> InMemoryBus:
    return InMemoryBus()


@pytest.fixture
def registry(clock: ManualClock) -> FleetRegistry:
    return FleetRegistry(clock=clock)


@pytest.fixture
def make_state() -> StateFactory:
    """``make_state(uav_id, x_m, y_m, **fields)``: a valid UavState (idle, unassigned by default)."""
    seqs: dict[str, int] = {}

    def make(uav_id: str, x_m: float = 500.0, y_m: float = 0.0, **fields: Any) -> UavState:
        seq = seqs.get(uav_id, 0)
        seqs[uav_id] = seq + 1
        base: dict[str, Any] = {
            "uav_id": uav_id,
            "seq": seq,
            "t_s": 0.0,
            "stamp_ns": 1_700_000_000_000_000_000,
            "x_m": x_m,
            "y_m": y_m,
            "z_m": 120.0,
            "heading_rad": 0.0,
            "airspeed_mps": 20.0,
            "turn_rate_radps": 0.0,
            "vx_mps": 20.0,
            "vy_mps": 0.0,
            "mode": "idle",
        }
        base.update(fields)
        return UavState(**base)

    return make


@pytest.fixture
def writer(tmp_path: Path) -> Iterator[TelemetryWriter]:
    """A real telemetry writer on a fresh SQLite file (short batches)."""
    url = f"sqlite:///{tmp_path / 'ingest.db'}"
    upgrade(url)
    engine = make_engine(url)
    w = TelemetryWriter(engine, max_delay_s=0.02)
    yield w
    w.close()
    engine.dispose()
