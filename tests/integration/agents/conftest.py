"""Real processes and a real Zenoh router on loopback for the agent tests."""

from __future__ import annotations

import json
import time
from typing import Any

import pytest
import zenoh

from protocol import Keys
from protocol.presets import load_preset
from skyring.offline import simulate_spec


def host_stats(session: zenoh.Session, keys: Keys, host_id: str, timeout_s: float = 3.0) -> dict[str, Any]:
    """Ask an agent host for its counters (bounded retries)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for reply in session.get(f"{keys.prefix}/agent/{host_id}/stats", timeout=1.0):
            if reply.ok is not None:
                return dict(json.loads(reply.ok.payload.to_bytes()))
        time.sleep(0.1)
    raise AssertionError(f"no stats from {host_id}")


@pytest.fixture(scope="session")
def offline_reference() -> dict[str, Any]:
    """`skyring sim` metrics of the two 4-UAV presets (the yardstick for the swarm)."""
    out = {}
    for name in ("paper-4uav-ring", "paper-4uav-chain"):
        m = simulate_spec(load_preset(name), duration_s=1000.0, dt_s=0.05, record=False).metrics[0]
        out[name] = m
    return out
