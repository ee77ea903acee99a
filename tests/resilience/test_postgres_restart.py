"""Resilience 4: PostgreSQL killed (``pg_ctl -m immediate``) and down 5 s in the middle of a
mission's telemetry, under a real storage worker (``python -m server.ingest.worker``) fed by a real
Zenoh publisher of 50 UAVs at 10 Hz through a router on a free loopback port.

The invariant (server.store.writer): within the writer's bound nothing is dropped — every
published ``(uav_id, seq)`` is in the store exactly once after the database is back and the
backlog is written — and the writer saw the outage (failed attempts, one outage, a backlog).
Timings are printed (``RESILIENCE {json}``) and checked only against generous sanity bounds.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pytest
import zenoh
from sqlalchemy import text

from protocol.zenoh_config import build_config, free_loopback_port, has_match, open_router
from server.store import make_engine, upgrade
from tests.resilience.load import JsonLines, declare_publishers, state_payload
from tests.waiting import wait_until

if TYPE_CHECKING:
    from tests.resilience.conftest import PgCluster

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]

N_UAVS = 50
RATE_HZ = 10.0
BEFORE_S = 3.0  # publishing before the kill
DOWN_S = 5.0  # from the kill returning to the restart
AFTER_S = 3.0  # publishing after the restart
QUEUE_SIZE = 100_000  # the worker's default bound, far above what 5 s of this fleet needs


class Worker:
    """The storage worker as a child process; every report line it prints is kept (:attr:`reports`)."""

    def __init__(self, endpoint: str, database_url: str) -> None:
        cmd = [sys.executable, "-m", "server.ingest.worker", "--connect", endpoint, "--database-url", database_url,
               "--report-s", "0.1", "--queue-size", str(QUEUE_SIZE)]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        self.reports = JsonLines(self.proc.stdout)
        self.ready = self.reports.ready

    def latest(self) -> dict[str, Any]:
        return self.reports.latest()

    def stop(self) -> dict[str, Any]:
        """SIGTERM, wait for the exit and the final report (which it returns)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)
        self.reports.join(5)
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        return self.latest()


def _publish(session: zenoh.Session, ticks: int, sent: list[int]) -> Callable[[], None]:
    """A loop putting one state per UAV every 1/RATE_HZ s for ``ticks`` ticks (BLOCK: never
    dropped on the way); ``sent[0]`` counts the puts."""
    pubs = declare_publishers(session, [f"uav-{i}" for i in range(N_UAVS)])
    assert wait_until(lambda: all(has_match(p) for p in pubs), 15.0), "the worker's subscriber never matched"

    def run() -> None:
        t0 = time.monotonic()
        for tick in range(ticks):
            time.sleep(max(0.0, t0 + tick / RATE_HZ - time.monotonic()))
            for i, pub in enumerate(pubs):
                pub.put(state_payload(f"uav-{i}", tick, RATE_HZ))
                sent[0] += 1

    return run


def test_a_postgres_restart_mid_mission_drops_and_duplicates_no_sample(
    pg_cluster: PgCluster, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    url = pg_cluster.url
    upgrade(url)
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ticks = round((BEFORE_S + DOWN_S + AFTER_S) * RATE_HZ)
    sent = [0]
    with open_router(port):
        worker = Worker(endpoint, url)
        peer: zenoh.Session | None = None
        try:
            assert worker.ready.wait(20), "the storage worker never became ready"
            peer = zenoh.open(build_config(mode="peer", connect=[endpoint]))
            publisher = threading.Thread(target=_publish(peer, ticks, sent), name="publisher", daemon=True)
            publisher.start()
            assert wait_until(lambda: worker.latest().get("written", 0) > 0, BEFORE_S + 5), worker.latest()
            time.sleep(max(0.0, BEFORE_S - 1.0))  # well inside the mission, batches going in
            written_before = worker.latest()["written"]
            pg_cluster.stop("immediate")
            t_down = time.monotonic()
            time.sleep(DOWN_S)
            pg_cluster.start()
            down_s = time.monotonic() - t_down
            publisher.join(BEFORE_S + DOWN_S + AFTER_S + 20)
            assert not publisher.is_alive(), "the publisher was held up (back-pressure) far beyond its schedule"
            t_up = time.monotonic()
            assert wait_until(lambda: worker.latest().get("written", 0) >= sent[0], 30.0), worker.latest()
            stored_after_s = time.monotonic() - t_up
        finally:
            if peer is not None:
                peer.close()  # type: ignore[no-untyped-call]
            final = worker.stop()
    assert worker.proc.returncode == 0

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            rows, distinct, per_uav = conn.execute(
                text("SELECT count(*), count(DISTINCT (uav_id, seq)), count(DISTINCT uav_id) FROM telemetry")
            ).one()
            missing = conn.execute(
                text("SELECT count(*) FROM generate_series(0, :n - 1) AS u(i) CROSS JOIN generate_series(0, :t - 1)"
                     " AS s(q) WHERE NOT EXISTS (SELECT 1 FROM telemetry WHERE uav_id = 'uav-' || u.i AND seq = s.q)"),
                {"n": N_UAVS, "t": ticks},
            ).scalar_one()  # fmt: skip
    finally:
        engine.dispose()
    published = sent[0]
    resilience_report({
        "test": "postgres_restart", "published": published, "stored": rows, "duplicates": rows - distinct,
        "missing": missing, "max_queue_depth": final["max_queue_depth"], "catch_up_s": round(final["catch_up_s"], 3),
        "down_s": round(down_s, 3), "outage_s": round(final["outage_s"], 3), "write_errors": final["write_errors"],
        "dropped": final["dropped"], "commits_recovered": final["commits_recovered"],
        "stored_after_publishing_s": round(stored_after_s, 3), "written_before_kill": written_before,
    })  # fmt: skip

    assert published == N_UAVS * ticks
    assert (rows, distinct, rows - distinct, missing, per_uav) == (published, published, 0, 0, N_UAVS)
    assert final["dropped"] == 0 and final["written"] == published
    assert final["outages"] == 1 and final["write_errors"] >= 1 and final["store_unavailable"] == 0
    # It buffered the outage: at least half of what 5 s of this fleet publishes was queued at once.
    assert N_UAVS * RATE_HZ * DOWN_S / 2 <= final["max_queue_depth"] <= QUEUE_SIZE
    # Generous sanity bounds on the timings (2 cores shared with other work).
    assert DOWN_S <= down_s < DOWN_S + 10
    assert DOWN_S * 0.8 <= final["outage_s"] < down_s + 10  # the first attempt after the restart went through
    assert 0 <= final["catch_up_s"] < 10
