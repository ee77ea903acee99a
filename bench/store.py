"""Benchmark of the telemetry store: rows/s into SQLite and PostgreSQL. Prints one JSON object.

For each backend and each of ``--rounds`` rounds (median reported), on a freshly migrated
database (a new SQLite file in a temporary directory; a new schema in a scratch PostgreSQL
database created through ``--postgres-url`` and dropped at the end):

- ``writer``: ``--rows`` UavState samples from ``--uavs`` UAVs (default 100) offered to a :class:`TelemetryWriter`
  (batches of ``--batch-size``, a queue big enough to drop nothing), timed from the first
  ``offer`` until ``flush`` returns: the end-to-end rate of the ground station's ingest path,
  row building and queueing included;
- ``core``: the same rows, prebuilt as dicts, inserted with SQLAlchemy Core ``insert()``
  executemany, one transaction per batch of ``--batch-size``: the database path alone.

Not a test: on this 2-core machine numbers move by ±30 % with other load. Many UAVs and many rows
are the hard case for an index that leads with the UAV (each commit touches one leaf page per UAV):
``--uavs 4000 --rows 1000000`` is the server benchmark's shape. Results, dated: docs/capacity.md.

    python bench/store.py [--rows 100000] [--uavs 100] [--batch-size 10000] [--rounds 3] [--postgres-url URL]
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import sqlalchemy
from sqlalchemy import Engine

from protocol.messages import UavState
from server.store import repo
from server.store.db import make_engine
from server.store.migrate import upgrade
from server.store.scratch import DEFAULT_ADMIN_URL, create_schema, postgres_unavailable, scratch_database
from server.store.writer import DEFAULT_BATCH_SIZE, TelemetryWriter


def make_samples(n_rows: int, n_uavs: int = 100) -> list[UavState]:
    """``n_rows`` states from ``n_uavs`` UAVs, interleaved as they would arrive."""
    out = []
    for i in range(n_rows):
        seq, u = divmod(i, n_uavs)
        t = seq * 0.1
        out.append(
            UavState(
                uav_id=f"uav-{u}",
                seq=seq,
                t_s=t,
                stamp_ns=1_765_000_000_000_000_000 + i * 1000,
                x_m=300.0 + u,
                y_m=-120.5 + t,
                z_m=120.0,
                heading_rad=1.5 + 0.01 * t,
                airspeed_mps=20.0,
                turn_rate_radps=0.0667,
                vx_mps=-6.5,
                vy_mps=19.1,
                mode="tracking",
                mission_id="m-bench",
                slot=u,
                estimate_x_mps=0.1,
                estimate_y_mps=-0.2,
                range_m=300.0,
                bearing_rad=0.5,
            )
        )
    return out


def run_writer(engine: Engine, samples: list[UavState], batch_size: int) -> dict[str, Any]:
    with TelemetryWriter(engine, maxsize=len(samples) + 1, batch_size=batch_size) as writer:
        t0 = time.perf_counter()
        for s in samples:
            writer.offer(s, mission_id="m-bench")
        if not writer.flush(timeout=600):
            raise RuntimeError("writer did not finish within 600 s")
        elapsed = time.perf_counter() - t0
        stats = writer.stats()
    if stats["written"] != len(samples):
        raise RuntimeError(f"writer stored {stats['written']} of {len(samples)} rows: {stats}")
    return {
        "rows_per_s": len(samples) / elapsed,
        "batches": stats["batches"],
        "dropped": stats["dropped"],
        "max_lag_s": stats["max_lag_s"],
    }


def run_core(engine: Engine, samples: list[UavState], batch_size: int) -> dict[str, Any]:
    rx = time.time_ns()
    rows = [repo.telemetry_row(s, received_ns=rx, mission_id="m-bench") for s in samples]
    t0 = time.perf_counter()
    for i in range(0, len(rows), batch_size):
        with engine.begin() as conn:
            repo.insert_telemetry(conn, rows[i : i + batch_size])
    elapsed = time.perf_counter() - t0
    return {"rows_per_s": len(rows) / elapsed}


def measure(fresh_url: Callable[[], str], samples: list[UavState], batch_size: int, rounds: int) -> dict[str, Any]:
    """Median over rounds of each method, every round on a new, migrated database."""
    out: dict[str, Any] = {}
    for name, method in (("writer", run_writer), ("core", run_core)):
        results = []
        for _ in range(rounds):
            url = fresh_url()
            upgrade(url)
            engine = make_engine(url)
            try:
                results.append(method(engine, samples, batch_size))
                with engine.connect() as conn:
                    stored = sum(repo.telemetry_count_by_uav(conn, "m-bench").values())
                if stored != len(samples):
                    raise RuntimeError(f"{name}: {stored} rows stored, {len(samples)} expected")
            finally:
                engine.dispose()
        rates = [r["rows_per_s"] for r in results]
        out[f"{name}_rows_per_s"] = round(statistics.median(rates))
        out[f"{name}_rows_per_s_all"] = [round(r) for r in rates]
        if name == "writer":
            out["writer_batches"] = results[-1]["batches"]
            out["writer_dropped"] = results[-1]["dropped"]
            out["writer_max_lag_s"] = round(max(r["max_lag_s"] for r in results), 3)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=100_000)
    parser.add_argument("--uavs", type=int, default=100)
    parser.add_argument("--batch-size", type=int, default=DEFAULT_BATCH_SIZE)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--postgres-url", default=os.environ.get("SKYRING_TEST_POSTGRES_URL", DEFAULT_ADMIN_URL))
    args = parser.parse_args(argv)
    for name in ("rows", "uavs", "batch_size", "rounds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")

    samples = make_samples(args.rows, args.uavs)
    out: dict[str, Any] = {
        "rows": args.rows,
        "uavs": args.uavs,
        "batch_size": args.batch_size,
        "rounds": args.rounds,
        "python": sys.version.split()[0],
        "sqlalchemy": sqlalchemy.__version__,
        "sqlite_library": sqlite3.sqlite_version,
        "cpus": os.cpu_count(),
    }

    with tempfile.TemporaryDirectory(prefix="skyring-bench-") as tmp:
        counter = iter(range(10**6))
        out["sqlite"] = measure(
            lambda: f"sqlite:///{Path(tmp) / f'bench-{next(counter)}.db'}", samples, args.batch_size, args.rounds
        )

    reason = postgres_unavailable(args.postgres_url)
    if reason is not None:
        out["postgresql"] = {"error": f"unreachable: {reason}"}
    else:
        with scratch_database(args.postgres_url, prefix="skyring_bench") as db:
            schemas = iter(range(10**6))
            out["postgresql"] = measure(
                lambda: create_schema(db, f"bench_{next(schemas)}"), samples, args.batch_size, args.rounds
            )
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
