"""The telemetry storage process: Zenoh → decode → seq counting → batch writer → store (DESIGN §6, §9).

``python -m server.ingest.worker --connect tcp/127.0.0.1:7447 --database-url URL ...``

The ground station stores telemetry in this process by default (``SKYRING_INGEST_PROCESS``), so that
decoding and inserting every sample of a fleet has an interpreter of its own instead of competing for
the GIL with the API and the fleet watch (docs/capacity.md). It opens a Zenoh *client* session to the
router, declares one subscriber on ``{prefix}/uav/*/state`` with a bounded FIFO channel, and one
thread drains it in batches: decode (:func:`protocol.decode`), count malformed payloads and ``seq``
gaps (:class:`server.ingest.states.SeqCounter`, from the newest ``seq`` stored per UAV: what was sent
while no worker ran counts too), offer the batch to a :class:`~server.store.TelemetryWriter`.
Each state is judged for plausibility first (:class:`server.ingest.states.StateGate`, with the
limits the station sends on stdin, :mod:`server.ingest.gate_link`): a quarantined one is neither
stored nor relayed, and is noted in the next report (``quarantined_uavs``).

The drain never waits for the store (issue 13): when storage falls behind (a PostgreSQL restart, a
slow disk) the writer's queue, bounded by ``--queue-size`` samples (~0.7 kB each decoded), takes the
backlog in this process's memory, and what exceeds the bound is counted in ``dropped_queue_full``.
So a slow store never holds Zenoh's delivery: the router never waits on this link, and neither the
station's live view (the relay) nor any BLOCK publisher (the agents, whose neighbour states go
through the same router) slows down. With ``--relay-fd N`` the admitted states also go to the
station on that pipe, the newest per UAV every 10 ms (:mod:`server.ingest.relay`).

Protocol with its parent, on stdout, one JSON object per line: ``{"ready": true}`` once the subscriber
is declared, then every ``--report-s`` the counters (``received``, ``decoded``, ``malformed``,
``gaps``, ``out_of_order``, the writer's ``written``, ``dropped``, ``queue_depth``, ``batches``,
``write_errors``, ``max_lag_s``, ...; ``linked``; with a relay ``relay_frames``, ``relay_states``).
Its stdin takes ``{"limits": ...}`` lines (:func:`server.ingest.gate_link.limits_line`).
SIGTERM (or stdin closing) stops it: subscriber undeclared, queue written, a last report, exit 0.
Errors in arguments exit 2 with one line on stderr.

With ``--hold-fd N`` it does its imports and checks its arguments, then waits until a byte arrives
on that pipe before it opens the store and the bus (issue 16 target 6): the station spawns it before
migrating the store, so the worker's ~1 s of imports runs on the other core meanwhile, and releases
it once the store is migrated and the router listens. The pipe closing first (the station stopping
or gone) ends it with status 0, having opened nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import itertools
import json
import logging
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]

log = logging.getLogger("skyring.server.ingest_worker")

_DRAIN_BATCH = 1000
"""Samples taken from the Zenoh channel at a time (decoded, counted and queued together)."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m server.ingest.worker", description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", default=[], help="router endpoint (repeatable)")
    p.add_argument("--zenoh-config", type=Path, help="Zenoh JSON5 config file instead of --connect")
    p.add_argument("--credentials", type=Path, help="bus credentials file (mode 0600; protocol.bus_auth)")
    p.add_argument(
        "--no-own-zid", action="store_true", help="leave the file's ZID out (a file shared with the station)"
    )
    p.add_argument("--insecure-bus", action="store_true", help="no bus authentication")
    p.add_argument("--prefix", default="skyring")
    p.add_argument("--database-url", required=True)
    p.add_argument("--batch-size", type=int, default=10_000)
    p.add_argument("--max-delay-s", type=float, default=0.2)
    p.add_argument("--queue-size", type=int, default=100_000)
    p.add_argument("--report-s", type=float, default=0.2)
    p.add_argument("--channel-size", type=int, default=20_000, help="Zenoh FIFO channel capacity (samples)")
    p.add_argument("--no-gate", action="store_true", help="store every state unjudged (plausibility_gate off)")
    p.add_argument("--relay-fd", type=int, help="write the newest decoded states to this pipe (server.ingest.relay)")
    p.add_argument("--hold-fd", type=int, help="wait for a byte on this pipe before opening the store and the bus")
    return p


def _held(fd: int) -> bool:
    """Wait on the hold pipe: True once released (a byte), False if it closed first (module docstring).
    OSError for a descriptor that is not open."""
    try:
        return os.read(fd, 1) != b""
    finally:
        with contextlib.suppress(OSError):
            os.close(fd)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    import zenoh

    from protocol import Keys, MalformedCounter
    from protocol.shutdown import on_shutdown
    from protocol.zenoh_config import auth_opted_out, build_config
    from server.bus.zenoh_bus import decode_state_sample
    from server.ingest.gate_link import MAX_NOTES, parse_limits_line
    from server.ingest.relay import RelaySender
    from server.ingest.states import SeqCounter, StateGate, ingest_report, store, stored_seqs
    from server.store import TelemetryWriter, make_engine

    try:
        if not (0.01 <= args.report_s <= 10):
            raise ValueError(f"--report-s must be in [0.01, 10], got {args.report_s}")
        if not (1 <= args.channel_size <= 10_000_000):
            raise ValueError(f"--channel-size must be in 1..10000000, got {args.channel_size}")
        keys = Keys(args.prefix)
        if args.credentials is None and not (args.insecure_bus or auth_opted_out()):
            raise ValueError("give --credentials FILE, or --insecure-bus (SKYRING_ZENOH_AUTH=false)")
        conf = build_config(
            mode="client" if args.connect else None,
            connect=args.connect,
            config_file=args.zenoh_config,
            credentials=args.credentials,
            own_zid=not args.no_own_zid,
        )
    except ValueError as e:
        sys.stderr.write(f"ingest worker: error: {e}\n")
        return 2
    if args.hold_fd is not None:
        try:
            if not _held(args.hold_fd):
                return 0  # the station stopped before the store was ready: nothing was opened
        except OSError as e:
            sys.stderr.write(f"ingest worker: error: --hold-fd {args.hold_fd}: {e.strerror}\n")
            return 2
    try:
        engine = make_engine(args.database_url)
        writer = TelemetryWriter(
            engine, maxsize=args.queue_size, batch_size=args.batch_size, max_delay_s=args.max_delay_s
        )
    except ValueError as e:
        sys.stderr.write(f"ingest worker: error: {e}\n")
        return 2
    malformed = MalformedCounter()
    # implausible states are not stored and move no seq baseline; the baseline starts from the store's
    # newest seq per UAV, so what was sent while no ingest ran (a killed server) is counted in gaps
    # judged once, here, with the limits the station sends (server.ingest.gate_link); only what is
    # admitted is relayed to the station
    gate = StateGate(enabled=not args.no_gate)
    counter = SeqCounter(gate, last_seq=stored_seqs(engine))
    stop = threading.Event()
    relay: RelaySender | None = None
    if args.relay_fd is not None:
        try:
            os.fstat(args.relay_fd)
        except OSError as e:
            sys.stderr.write(f"ingest worker: error: --relay-fd {args.relay_fd}: {e.strerror}\n")
            writer.close(timeout=5.0)
            return 2
        relay = RelaySender(args.relay_fd)

    def handle(samples: list[zenoh.Sample]) -> None:
        states = [s for sample in samples if (s := decode_state_sample(sample, keys, malformed)) is not None]
        if states:
            # judged, counted and queued (never waits: beyond the queue's bound, dropped, counted), then
            # relayed: the station's live view gets only what was admitted
            admitted = store(states, counter, writer)
            if admitted and relay is not None:
                relay.put(admitted)

    def report(**extra: Any) -> None:
        notes = gate.take_quarantined()
        line = {
            **ingest_report(counter, malformed, writer),
            **({"quarantined_uavs": dict(itertools.islice(notes.items(), MAX_NOTES))} if notes else {}),
            "linked": linked(),
            **({"relay_frames": relay.frames, "relay_states": relay.states} if relay is not None else {}),
            **extra,
        }
        sys.stdout.write(json.dumps(line) + "\n")
        sys.stdout.flush()

    # not stop.set() in a handler: it deadlocked when the signal landed while the main thread held the
    # event's lock inside stop.wait (seen: a worker orphaned for 47 min after its station's SIGTERM)
    on_shutdown(stop.set)

    def watch_parent() -> None:  # stdin closes when the parent dies: do not outlive it
        # the missions' limits, a line each time they change. Read from the descriptor, not through
        # sys.stdin: a daemon thread blocked in a buffered read holds that object's lock, and the
        # interpreter's shutdown then aborts (SIGABRT) trying to close it.
        pending = b""
        with contextlib.suppress(OSError):
            while chunk := os.read(0, 65536):
                *lines, pending = (pending + chunk).split(b"\n")
                for raw in lines:
                    try:
                        gate.set_limits(parse_limits_line(raw))
                    except ValueError as e:  # a bad line changes nothing
                        log.warning("ignored a limits line from the station: %s", e)
                if len(pending) > 1 << 20:
                    log.warning("ignored an overlong limits line from the station")
                    pending = b""
        stop.set()

    threading.Thread(target=watch_parent, name="parent-watch", daemon=True).start()
    session = zenoh.open(conf)
    sub = session.declare_subscriber(keys.all_uav_states, zenoh.handlers.FifoChannel(args.channel_size))

    def linked() -> bool:
        """Whether the session reaches a router or a peer (else nothing can arrive)."""
        try:
            return bool(session.info.routers_zid() or session.info.peers_zid())
        except zenoh.ZError:
            return False

    def drain() -> None:  # batches of what the channel holds, until stopped and empty
        while True:
            samples = []
            for _ in range(_DRAIN_BATCH):
                sample = sub.try_recv()
                if sample is None:
                    break
                samples.append(sample)
            if samples:
                handle(samples)
            elif stop.is_set():
                return
            else:
                stop.wait(0.002)

    # what exists now lives as long as the worker: keep full collections from walking it again
    # (measured: 40 ms pauses of the whole worker every few seconds at 10 k states/s without this)
    gc.collect()
    gc.freeze()
    drainer = threading.Thread(target=drain, name="skyring-ingest-drain", daemon=True)
    drainer.start()
    try:
        sys.stdout.write(json.dumps({"ready": True}) + "\n")
        report()  # at once: the parent trusts the relay only once it has a report
        while not stop.wait(args.report_s):
            report()
    except BrokenPipeError:
        stop.set()
    finally:
        stop.set()
        drainer.join(30.0)
        sub.undeclare()  # type: ignore[no-untyped-call]
        writer.close(timeout=30.0)
        if relay is not None:
            relay.close()
        session.close()  # type: ignore[no-untyped-call]
        engine.dispose()
        with contextlib.suppress(BrokenPipeError, ValueError):
            report(final=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
