"""Micro-benchmark of the wire codec (protocol.codec): prints one JSON object.

    .venv/bin/python bench/codec.py [--seconds S]

For each message type: payload size, and encode / decode throughput (msgs/s, median of
5 timed rounds) through the public ``encode`` / ``decode`` (validation included), next to
raw msgspec for reference. Single-threaded; keep other load off the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import msgspec

from protocol import (
    MAX_COMMAND_BYTES,
    Command,
    CommandReply,
    GcsEvent,
    Message,
    TargetState,
    UavState,
    decode,
    encode,
)
from protocol.control import control_params
from protocol.presets import load_preset

STAMP_NS = 1_765_000_000_123_456_789


def samples() -> dict[str, Message]:
    spec = load_preset("paper-4uav-ring")
    return {
        "uav_state": UavState(
            uav_id="uav-12",
            seq=123_456,
            t_s=1234.56789,
            stamp_ns=STAMP_NS,
            x_m=-287.123456789,
            y_m=93.987654321,
            z_m=120.0,
            heading_rad=2.0123456789,
            airspeed_mps=21.3456789,
            turn_rate_radps=0.0666666667,
            vx_mps=-6.543210987,
            vy_mps=-20.12345678,
            mode="tracking",
            mission_id="m-42",
            slot=3,
            estimate_x_mps=0.0,
            estimate_y_mps=0.0,
            range_m=300.00123,
            bearing_rad=2.81234567,
        ),
        "target_state": TargetState(
            target_id="t-1",
            seq=12_345,
            t_s=1234.5,
            stamp_ns=STAMP_NS,
            x_m=1234.5,
            y_m=-98.25,
            vx_mps=3.0,
            vy_mps=-1.5,
        ),
        "command_reply": CommandReply(
            command_id="0f8e2a7c-1b3d-4c5e-9f00-123456789abc",
            uav_id="uav-12",
            ok=True,
            reason="",
            stamp_ns=STAMP_NS,
            t_s=12.5,
            mode="hold",
        ),
        "gcs_event": GcsEvent(
            type="uav.lost",
            mission_id="m-42",
            detail={"uav_id": "uav-3", "last_seen_s": 3.2},
            stamp_ns=STAMP_NS,
            t_s=812.25,
        ),
        "command_assign_4uav": Command(
            op="assign",
            command_id="c-1",
            stamp_ns=STAMP_NS,
            t_s=0.0,
            mission_id="m-42",
            slot=1,
            neighbour_ids=("uav-2",),
            spacing_rad=spec.spacing_rad,
            control=control_params(spec),
            t0_ns=STAMP_NS,
            time_scale=1.0,
            target_id="t-1",
        ),
    }


def rate(fn: Callable[[], Any], seconds: float) -> float:
    """Median calls/s over 5 rounds of about ``seconds / 5`` each."""
    n = 1
    while True:  # calibrate: double until one batch takes >= 20 ms (bounded by 2**24 calls)
        t = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t
        if dt >= 0.02 or n >= 2**24:
            break
        n *= 2
    per_round = max(1, int(n * (seconds / 5) / max(dt, 1e-9)))
    rates = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(per_round):
            fn()
        rates.append(per_round / (time.perf_counter() - t))
    return statistics.median(rates)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=0.2, help="timed seconds per measurement")
    args = parser.parse_args(argv)
    raw_encoder = msgspec.json.Encoder()
    out: dict[str, Any] = {"python": sys.version.split()[0], "msgspec": msgspec.__version__, "results": {}}
    for name, msg in samples().items():
        data = encode(msg)
        kind = type(msg)
        limit = MAX_COMMAND_BYTES if kind is Command else 64 * 1024
        row: dict[str, Any] = {
            "bytes": len(data),
            "encode_msgs_per_s": round(rate(partial(encode, msg), args.seconds)),
            "decode_msgs_per_s": round(rate(partial(decode, data, kind, max_bytes=limit), args.seconds)),
        }
        if kind is not Command:
            raw_decoder = msgspec.json.Decoder(kind)
            row["raw_msgspec_encode_msgs_per_s"] = round(rate(partial(raw_encoder.encode, msg), args.seconds))
            row["raw_msgspec_decode_msgs_per_s"] = round(rate(partial(raw_decoder.decode, data), args.seconds))
        row["encode_us"] = round(1e6 / row["encode_msgs_per_s"], 3)
        row["decode_us"] = round(1e6 / row["decode_msgs_per_s"], 3)
        out["results"][name] = row
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
