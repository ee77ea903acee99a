"""Micro-benchmark of the WebSocket hub's work per client (server.hub): prints one JSON object.

    .venv/bin/python bench/hub.py [--uavs 2000] [--clients 1,10] [--rounds 30] [--batch 200]

A real :class:`server.hub.fanout.Hub` on an asyncio loop, ``--clients`` connections (sockets that
only count what they are sent) subscribed to one mission's ``state`` channel at 10 Hz, and rounds
of ``--uavs`` UavStates offered as the station does (:meth:`Hub.publish_states` in relay batches of
``--batch``). The hub's clock is the bench's: it moves 0.1 s a round, so every round is due at once
and nothing sleeps. A round ends when every client has been sent its frame. Figure: process CPU
time per round (offer, flush, encode, queue and the sockets' send calls; no socket I/O), median and
worst of ``--repeats`` timed groups of ``--rounds`` rounds, for each client count, with the ratio of
the per-client part (``(t(S) - t(1)) / (S - 1)``). Single-threaded; keep other load off the machine.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time
from datetime import UTC, datetime
from typing import Any

from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)

from protocol import UavState
from server.clock import ManualClock
from server.hub.fanout import Hub

MISSION = "bench-hub"


class CountingSocket:
    """An accepted connection that counts the state frames and bytes it is sent."""

    def __init__(self) -> None:
        self.incoming: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self.frames = 0
        self.bytes = 0

    async def receive(self) -> dict[str, Any]:
        return await self.incoming.get()

    async def send_text(self, data: str) -> None:
        if data.startswith('{"op":"state"'):
            self.frames += 1
            self.bytes += len(data)

    async def close(self, code: int = 1000, reason: str | None = None) -> None:
        return None


def rounds_of(uavs: int, n: int) -> list[list[UavState]]:
    """``n`` rounds of ``uavs`` states, 0.1 s of mission time apart."""
    common: dict[str, Any] = {
        "z_m": 120.0, "heading_rad": 1.5, "airspeed_mps": 20.0, "turn_rate_radps": 0.01, "vx_mps": -6.5,
        "vy_mps": 19.1, "mode": "tracking", "mission_id": MISSION, "estimate_x_mps": 0.0, "estimate_y_mps": 0.0,
        "range_m": 2000.0, "bearing_rad": 0.5, "y_m": -120.5,
    }  # fmt: skip
    return [
        [
            UavState(
                uav_id=f"b-{i}", seq=k, t_s=round(0.1 * k, 3), stamp_ns=time.time_ns(), x_m=2000.0 + i, slot=i, **common
            )
            for i in range(uavs)
        ]
        for k in range(n)
    ]


async def _until(predicate: Any, what: str) -> None:
    for _ in range(100_000):
        if predicate():
            return
        await asyncio.sleep(0)
    raise RuntimeError(f"the hub never {what}")


async def measure(clients: int, uavs: int, rounds: int, repeats: int, batch: int) -> dict[str, Any]:
    """CPU ms per round with ``clients`` subscribers (module docstring)."""
    clock = ManualClock()
    hub = Hub(version="bench", queue_size=256, clock=clock)
    socks = [CountingSocket() for _ in range(clients)]
    tasks = [asyncio.create_task(hub.serve(s, "bench")) for s in socks]
    subscribe = json.dumps({"op": "subscribe", "mission_id": MISSION, "channels": ["state"], "max_rate_hz": 10})
    for s in socks:
        s.incoming.put_nowait({"type": "websocket.receive", "text": subscribe})
    await _until(lambda: hub.subscribers(MISSION) == clients, "took the subscriptions")
    data = rounds_of(uavs, rounds * (repeats + 1))
    per_round_ms: list[float] = []
    k = 0
    for group in range(repeats + 1):  # the first group warms up
        t0 = time.process_time()
        for _ in range(rounds):
            clock.advance(0.1)
            states = data[k]
            for j in range(0, uavs, batch):
                hub.publish_states(MISSION, states[j : j + batch])
            k += 1
            await _until(lambda k=k: all(s.frames >= k for s in socks), "sent a round's frame to every client")
        if group:
            per_round_ms.append((time.process_time() - t0) / rounds * 1e3)
    for s in socks:
        s.incoming.put_nowait({"type": "websocket.disconnect", "code": 1000})
    await asyncio.wait_for(asyncio.gather(*tasks), 10.0)
    frame_bytes = socks[0].bytes / max(socks[0].frames, 1)
    return {
        "clients": clients,
        "cpu_ms_per_round": {"median": round(statistics.median(per_round_ms), 3), "worst": round(max(per_round_ms), 3)},
        "cpu_us_per_state": round(statistics.median(per_round_ms) * 1e3 / uavs, 3),
        "frame_bytes": round(frame_bytes),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=2000, help="UAVs of the mission (10-20000)")
    ap.add_argument("--clients", default="1,10", help="client counts, comma-separated (each 1-100)")
    ap.add_argument("--rounds", type=int, default=20, help="rounds per timed group (5-1000)")
    ap.add_argument("--repeats", type=int, default=5, help="timed groups (3-50)")
    ap.add_argument("--batch", type=int, default=200, help="states per publish_states call (1-20000)")
    args = ap.parse_args(argv)
    try:
        counts = [int(c) for c in args.clients.split(",")]
    except ValueError:
        ap.error(f"--clients must be comma-separated integers, got {args.clients!r}")
    for name, value, lo, hi in (
        ("--uavs", args.uavs, 10, 20000),
        ("--rounds", args.rounds, 5, 1000),
        ("--repeats", args.repeats, 3, 50),
        ("--batch", args.batch, 1, 20000),
        *(("--clients", c, 1, 100) for c in counts),
    ):
        if not lo <= value <= hi:
            ap.error(f"{name} must be in [{lo}, {hi}], got {value}")
    before = calibration()
    runs = [asyncio.run(measure(c, args.uavs, args.rounds, args.repeats, args.batch)) for c in counts]
    out: dict[str, Any] = {
        "bench": "hub",
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "uavs": args.uavs,
        "batch": args.batch,
        "runs": runs,
        "calibration": {"before": before, "after": calibration()},
    }
    one = next((r for r in runs if r["clients"] == 1), None)
    if one is not None:
        base = one["cpu_ms_per_round"]["median"]
        out["per_extra_client_ms_per_round"] = {
            str(r["clients"]): round((r["cpu_ms_per_round"]["median"] - base) / (r["clients"] - 1), 3)
            for r in runs
            if r["clients"] > 1
        }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
