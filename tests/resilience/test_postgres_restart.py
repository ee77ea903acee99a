"""Resilience 4: PostgreSQL killed (``pg_ctl -m immediate``) and down 5 s in the middle of a
mission's telemetry, under a real storage worker (``python -m server.ingest.worker``) fed by a
publisher process of 50 UAVs at 10 Hz (tests/resilience/load.py, BLOCK) through a real Zenoh router
on a free loopback port.

The invariant (server.store.writer): within the writer's bound nothing is dropped — every
published ``(uav_id, seq)`` is in the store exactly once after the database is back and the
backlog is written — and the writer saw the outage (failed attempts, one outage, a backlog).

The fleet stays live meanwhile (issue 13: a restart at 10 000 states/s left every UAV stale for
more than 50 s while the worker waited for room in its queue): the station's live feed (the
worker's relay pipe) and a neighbour's (a second session subscribed through the router) hear every
UAV throughout, never ``STALE_AFTER_S`` without a state (tests/resilience/live_feeds.py), nor
a tick of BLOCK puts held that long, beyond what the machine's own stalls explain (the load
process late for its next tick, the test process, which hosts the router, not running). Beyond
the bound (a queue smaller than the outage's backlog) the worker still never waits: the excess is
counted as dropped, every accepted sample is stored, and the fleet stays live too.

Timings are printed (``RESILIENCE {json}``) and checked only against generous sanity bounds.
"""

from __future__ import annotations

import itertools
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pytest
from sqlalchemy import text

from protocol.zenoh_config import free_loopback_port, open_router
from server.settings import Settings
from server.store import make_engine, upgrade
from tests.resilience.live_feeds import BusFeed, RelayFeed, StallMeter
from tests.resilience.load import JsonLines, LoadProcess, load_ids
from tests.waiting import wait_until

if TYPE_CHECKING:
    from tests.resilience.conftest import PgCluster

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]

N_UAVS = 50
RATE_HZ = 10.0
BEFORE_S = 3.0  # publishing before the kill
DOWN_S = 5.0  # from the kill returning to the restart
AFTER_S = 3.0  # publishing after the restart
UAVS = load_ids(N_UAVS)
QUEUE_SIZE = 100_000  # the worker's default bound, far above what 5 s of this fleet needs
SMALL_QUEUE = 1000  # 2 s of this fleet: a 5 s outage's backlog exceeds it
STALE_AFTER_S = Settings.model_fields["stale_after_s"].default  # the station's judgement (1 s)


class Worker:
    """The storage worker as a child process; every report line it prints is kept (:attr:`reports`)."""

    def __init__(self, endpoint: str, database_url: str, *, queue_size: int, relay: RelayFeed) -> None:
        cmd = [sys.executable, "-m", "server.ingest.worker", "--connect", endpoint, "--database-url", database_url,
               "--report-s", "0.1", "--queue-size", str(queue_size), "--relay-fd", str(relay.write_fd)]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, pass_fds=(relay.write_fd,)
        )
        relay.start()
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


def _outage(pg_cluster: PgCluster, queue_size: int) -> dict[str, Any]:
    """A load process of ``N_UAVS`` x ``RATE_HZ`` for BEFORE_S + DOWN_S + AFTER_S (BLOCK publishers,
    tests/resilience/load.py) with PostgreSQL down DOWN_S in the middle, into a worker with
    ``queue_size``; the figures (the worker's final report under ``final``, the store's counts, the
    live feeds' gaps over the outage and the catch-up, the publisher's own)."""
    url = pg_cluster.url
    upgrade(url)
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ticks = round((BEFORE_S + DOWN_S + AFTER_S) * RATE_HZ)
    relay = RelayFeed()
    with StallMeter() as meter, open_router(port), BusFeed(endpoint) as bus:
        worker = Worker(endpoint, url, queue_size=queue_size, relay=relay)
        load: LoadProcess | None = None
        try:
            assert worker.ready.wait(20), "the storage worker never became ready"
            load = LoadProcess(endpoint, uavs=N_UAVS, rate_hz=RATE_HZ, max_ticks=ticks)
            assert load.ready.wait(30), load.stderr()
            assert wait_until(lambda: worker.latest().get("written", 0) > 0, BEFORE_S + 5), worker.latest()
            time.sleep(max(0.0, BEFORE_S - 1.0))  # well inside the mission, batches going in
            written_before = worker.latest()["written"]
            pg_cluster.stop("immediate")
            t_down = time.monotonic()
            time.sleep(DOWN_S)
            pg_cluster.start()
            t_up = time.monotonic()
            down_s = t_up - t_down
            status = load.proc.wait(timeout=BEFORE_S + DOWN_S + AFTER_S + 20)  # raises if held up that long
            assert status == 0, load.stderr()
            t_published = time.monotonic()
            sent = N_UAVS * len(load.done())
            done = lambda: (r := worker.latest()).get("written", 0) + r.get("dropped", 0) >= sent  # noqa: E731
            assert wait_until(done, 30.0), worker.latest()
            stored_after_s = time.monotonic() - t_published
        finally:
            if load is not None:
                load.stop()
            final = worker.stop()
            relay.join(5.0)
    assert worker.proc.returncode == 0 and relay.error is None, relay.error
    # the live window: from the kill until the last tick's states (the catch-up runs inside it)
    ticks_done = load.done()
    mono_ns = time.time_ns() - time.monotonic_ns()  # wall ns - monotonic ns, to place the ticks
    last_put = (ticks_done[-1]["last_ns"] - mono_ns) * 1e-9
    t_end = min(t_published, last_put)
    in_window = [t for t in ticks_done if (t["first_ns"] - mono_ns) * 1e-9 >= t_down - 1.0]
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            rows, distinct, per_uav = conn.execute(
                text("SELECT count(*), count(DISTINCT (uav_id, seq)), count(DISTINCT uav_id) FROM telemetry")
            ).one()
            missing = conn.execute(
                text("SELECT count(*) FROM generate_series(0, :n - 1) AS u(i) CROSS JOIN generate_series(0, :t - 1)"
                     " AS s(q) WHERE NOT EXISTS (SELECT 1 FROM telemetry WHERE uav_id = 'load-' || lpad(u.i::text, 4,"
                     " '0') AND seq = s.q)"),
                {"n": N_UAVS, "t": len(ticks_done)},
            ).scalar_one()  # fmt: skip
    finally:
        engine.dispose()
    relay_gaps, bus_gaps = relay.max_gap_s(UAVS, t_down, t_end), bus.max_gap_s(UAVS, t_down, t_end)
    return {
        "published": sent, "ticks": ticks, "ticks_done": len(ticks_done), "stored": rows, "distinct": distinct,
        "duplicates": rows - distinct, "missing": missing, "uavs_stored": per_uav, "queue_size": queue_size,
        "final": final, "down_s": round(down_s, 3), "stored_after_publishing_s": round(stored_after_s, 3),
        "written_before_kill": written_before, "live_window_s": round(t_end - t_down, 3),
        "relay_max_gap_s": max(relay_gaps.values()), "relay_states_while_down": relay.count(t_down + 0.5, t_up),
        "bus_max_gap_s": max(bus_gaps.values()), "bus_states_while_down": bus.count(t_down + 0.5, t_up),
        # the publisher's own: the longest tick of puts (BLOCK: back-pressure would show here), and
        # how late beyond its period it began a tick after the last one's puts (its process starved)
        "put_tick_s_max": round(max((t["last_ns"] - t["first_ns"]) * 1e-9 for t in in_window), 3),
        "test_process_stall_s": meter.max_stall_s(t_down, t_end),
        "publisher_late_s": round(max(0.0, max(
            (b["first_ns"] - a["last_ns"]) * 1e-9 - 1 / RATE_HZ for a, b in itertools.pairwise(in_window)
        )), 3),
    }  # fmt: skip


def _report(f: dict[str, Any], report: Callable[[dict[str, Any]], str], test: str) -> None:
    final = f["final"]
    keys = ("max_queue_depth", "outage_s", "write_errors", "dropped", "dropped_queue_full", "commits_recovered")
    report({
        "test": test, **{k: v for k, v in f.items() if k not in ("final", "distinct")},
        **{k: final[k] for k in keys}, "catch_up_s": round(final["catch_up_s"], 3),
    })  # fmt: skip


def _assert_live(f: dict[str, Any]) -> None:
    """No UAV judged stale by the station or by a neighbour, and both heard states while the store was down."""
    per_uav_down = RATE_HZ * (DOWN_S - 0.5) * N_UAVS
    assert f["relay_states_while_down"] >= 0.5 * per_uav_down, f  # the relay coalesces: at most one per UAV per 10 ms
    assert f["bus_states_while_down"] >= 0.8 * per_uav_down, f
    # A machine stall is not the store's doing: the publisher's process late beyond its period, or
    # this process (the router's and the feeds') not running, adds to the bound (module docstring).
    machine_s = f["publisher_late_s"] + f["test_process_stall_s"]
    bound_s = STALE_AFTER_S + machine_s
    assert f["relay_max_gap_s"] < bound_s, f"the station's live feed went {f['relay_max_gap_s']} s silent: {f}"
    assert f["bus_max_gap_s"] < bound_s, f"the router's other subscriber went {f['bus_max_gap_s']} s silent: {f}"
    assert f["put_tick_s_max"] < bound_s, f"a tick's BLOCK puts were held up: {f}"


def _assert_outage_seen(f: dict[str, Any]) -> None:
    final = f["final"]
    assert final["outages"] == 1 and final["write_errors"] >= 1 and final["store_unavailable"] == 0
    # Generous sanity bounds on the timings (2 cores shared with other work).
    assert DOWN_S <= f["down_s"] < DOWN_S + 10
    assert DOWN_S * 0.8 <= final["outage_s"] < f["down_s"] + 10  # the first attempt after the restart went through
    assert 0 <= final["catch_up_s"] < 10


def test_a_postgres_restart_mid_mission_drops_and_duplicates_no_sample(
    pg_cluster: PgCluster, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    f = _outage(pg_cluster, QUEUE_SIZE)
    _report(f, resilience_report, "postgres_restart")
    final, published = f["final"], f["published"]
    assert f["ticks_done"] == f["ticks"] and published == N_UAVS * f["ticks"]
    assert (f["stored"], f["distinct"], f["duplicates"], f["missing"], f["uavs_stored"]) == (
        published, published, 0, 0, N_UAVS
    )  # fmt: skip
    assert final["dropped"] == 0 and final["written"] == published
    _assert_outage_seen(f)
    # It buffered the outage: at least half of what 5 s of this fleet publishes was queued at once.
    assert N_UAVS * RATE_HZ * DOWN_S / 2 <= final["max_queue_depth"] <= QUEUE_SIZE
    _assert_live(f)


def test_beyond_its_bound_the_worker_counts_what_it_drops_and_the_fleet_stays_live(
    pg_cluster: PgCluster, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    """A queue of SMALL_QUEUE (2 s of this fleet) against a 5 s outage: the worker does not wait for
    room (that would hold Zenoh's delivery, and every publisher behind the router): it drops what
    exceeds the bound, counted, and stores every sample it accepted, each once."""
    f = _outage(pg_cluster, SMALL_QUEUE)
    _report(f, resilience_report, "postgres_restart_beyond_bound")
    final, published = f["final"], f["published"]
    assert f["ticks_done"] == f["ticks"] and published == N_UAVS * f["ticks"]
    assert final["max_queue_depth"] == SMALL_QUEUE
    # the backlog beyond the bound: at least what 5 s publish minus the queue and a batch in flight
    assert final["dropped_queue_full"] >= N_UAVS * RATE_HZ * DOWN_S - 2 * SMALL_QUEUE, final
    assert final["dropped"] == final["dropped_queue_full"]  # none lost for another reason
    assert f["duplicates"] == 0 and f["stored"] == final["written"] == published - final["dropped"], f
    assert f["missing"] == final["dropped"], f  # what is not stored is exactly what was counted
    _assert_outage_seen(f)
    _assert_live(f)
