"""The telemetry storage process: Zenoh → decode → seq counting → batch writer → store (DESIGN §6, §9).

``python -m server.ingest_worker --connect tcp/127.0.0.1:7447 --database-url URL ...``

The ground station runs storage in its own process by default (``SKYRING_INGEST_PROCESS``):
receiving, decoding and inserting every sample of a fleet is the largest part of the server's
work, and in one process it competes for the GIL with the API, the WebSocket fan-out, the
fleet watch and the Zenoh callbacks that feed them; measured on 2 cores, one process lost
samples from ~20-30 k samples/s (bench/pipeline.py). Here the worker has its own interpreter.

It opens a Zenoh *client* session to the router (the embedded one or SKYRING_ZENOH_CONNECT),
declares one subscriber on ``{prefix}/uav/*/state`` with a bounded FIFO channel (no Python
callback per sample on Zenoh's thread), and one thread drains it: decode with
:func:`protocol.decode`, count malformed payloads and ``seq`` gaps (:class:`server.ingest.Ingest`),
offer each sample to a :class:`~server.store.TelemetryWriter`, *waiting* for room when its queue
is full. Nothing is dropped for speed: when storage falls behind, the FIFO fills, Zenoh stops
reading, and BLOCK publishers are slowed down (back-pressure) instead.

Protocol with its parent, on stdout, one JSON object per line: ``{"ready": true}`` once the
subscriber is declared, then every ``--report-s`` the counters (``received``, ``decoded``,
``malformed``, ``gaps``, ``out_of_order``, and the writer's ``written``, ``dropped``,
``queue_depth``, ``batches``, ``write_errors``, ``max_lag_s``, ...). SIGTERM (or stdin closing:
the parent is gone) stops it: subscriber undeclared, queue written, a last report, exit 0.
Errors in arguments exit 2 with one line on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

__all__ = ["main"]

log = logging.getLogger("skyring.server.ingest_worker")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m server.ingest_worker", description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", default=[], help="router endpoint (repeatable)")
    p.add_argument("--zenoh-config", type=Path, help="Zenoh JSON5 config file instead of --connect")
    p.add_argument("--prefix", default="skyring")
    p.add_argument("--database-url", required=True)
    p.add_argument("--batch-size", type=int, default=500)
    p.add_argument("--max-delay-s", type=float, default=0.2)
    p.add_argument("--queue-size", type=int, default=100_000)
    p.add_argument("--report-s", type=float, default=0.2)
    p.add_argument("--channel-size", type=int, default=20_000, help="Zenoh FIFO channel capacity (samples)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    import zenoh

    from protocol import Keys, MalformedCounter
    from protocol.zenoh_config import build_config
    from server.ingest import Ingest
    from server.store import TelemetryWriter, make_engine
    from server.zenoh_bus import decode_state_sample

    try:
        if not (0.01 <= args.report_s <= 10):
            raise ValueError(f"--report-s must be in [0.01, 10], got {args.report_s}")
        if not (1 <= args.channel_size <= 10_000_000):
            raise ValueError(f"--channel-size must be in 1..10000000, got {args.channel_size}")
        keys = Keys(args.prefix)
        conf = build_config(
            mode="client" if args.connect else None, connect=args.connect, config_file=args.zenoh_config
        )
        engine = make_engine(args.database_url)
        writer = TelemetryWriter(
            engine, maxsize=args.queue_size, batch_size=args.batch_size, max_delay_s=args.max_delay_s
        )
    except ValueError as e:
        sys.stderr.write(f"ingest worker: error: {e}\n")
        return 2
    malformed = MalformedCounter()
    ingest = Ingest(writer, live=False, block_s=10.0)  # a store stalled longer than this drops (counted)
    stop = threading.Event()

    def handle(sample: zenoh.Sample) -> None:
        state = decode_state_sample(sample, keys, malformed)
        if state is not None:
            ingest.on_state(state)

    def report(**extra: Any) -> None:
        c = ingest.counters()
        w = writer.stats()
        line = {
            **w,
            "received": c["received"] + malformed.total,
            "decoded": c["received"],
            "malformed": malformed.total,
            "gaps": c["gaps"],
            "out_of_order": c["out_of_order"],
            "uavs": c["uavs"],
            **extra,
        }
        sys.stdout.write(json.dumps(line) + "\n")
        sys.stdout.flush()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def watch_parent() -> None:  # stdin closes when the parent dies: do not outlive it
        with contextlib.suppress(OSError, ValueError):
            sys.stdin.read()
        stop.set()

    threading.Thread(target=watch_parent, name="parent-watch", daemon=True).start()
    session = zenoh.open(conf)
    sub = session.declare_subscriber(keys.all_uav_states, zenoh.handlers.FifoChannel(args.channel_size))

    def drain() -> None:
        while not stop.is_set():
            sample = sub.try_recv()
            if sample is None:
                stop.wait(0.002)
                continue
            handle(sample)
        while (sample := sub.try_recv()) is not None:  # what arrived before the stop
            handle(sample)

    drainer = threading.Thread(target=drain, name="skyring-ingest-drain", daemon=True)
    drainer.start()
    try:
        sys.stdout.write(json.dumps({"ready": True}) + "\n")
        sys.stdout.flush()
        while not stop.wait(args.report_s):
            report()
    except BrokenPipeError:
        stop.set()
    finally:
        stop.set()
        drainer.join(30.0)
        sub.undeclare()  # type: ignore[no-untyped-call]
        writer.close(timeout=30.0)
        session.close()  # type: ignore[no-untyped-call]
        engine.dispose()
        with contextlib.suppress(BrokenPipeError, ValueError):
            report(final=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
