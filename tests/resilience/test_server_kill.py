"""Resilience 2 of issue 13: the server killed (SIGKILL) during heavy ingest, mid-commit, and restarted.

Deployed as an operator would (tests/resilience/fleet.py): ``skyring router``, ``skyring serve`` in
client mode to it on a SQLite file, the target and two agent hosts flying the paper's 4-UAV ring;
plus the heavy ingest: a bounded publisher process of the test (tests/resilience/load.py) putting
valid states of 1000 more UAV ids at 10 Hz. Those ids have no liveliness token, so the station's
registry does not admit them (``SKYRING_FLEET_ADMIT_TOKENLESS`` stays false: they must not be listed,
commanded or judged next to the mission's UAVs); the storage worker stores every plausible state
whatever the registry admits, so all of them are ingested.

The kill: the storage worker — where the writer runs — is stopped (SIGSTOP) the moment the WAL file
changes, until one stop finds a transaction being written (frames after the WAL's last commit frame,
tests/resilience/wal.py) while the writer keeps up with the load (its newest committed load tick, read
beside it, at most :data:`KEEP_UP_TICKS` behind the publisher's); then it and the station are killed
(SIGKILL) together, as an OOM killer or ``docker kill`` ends a process group. After both are gone and
before the restart, the file is read with ``sqlite3``: those rows, ``C``, are what the writer had
committed. The server is restarted on the same file.

Invariants, with ``P`` the publisher's (uav, seq) samples, ``S`` the rows stored at the end, ``B`` the
writer batch size (``SKYRING_WRITER_BATCH_SIZE``, the default 10 000, set explicitly here):

1. ``PRAGMA integrity_check`` is ``ok`` after the kill and after the restart; no (uav_id, seq) twice in S.
2. Nothing committed is lost: every row of C (id, uav_id, seq, received_ns) is in S, and C holds
   every row a reader saw committed at the freeze.
3. The kill loses what was not committed and nothing else, at most one writer batch: ``L`` = the
   samples of P whose tick began before the SIGKILL and that are not in S is exactly those of them not
   in C (what the killed worker held: the batch it was committing, the next one filling, what was on
   the way), ``|L| <= B``, and every one is newer than its UAV's newest committed seq (the store keeps
   a prefix of each UAV, nothing between). The bound assumes what the issue's "one batch" does: a
   writer that keeps up, whose batches end by ``WRITER_MAX_DELAY_S`` (0.2 s, 1300-2000 rows here) long
   before ``B`` rows; a writer behind by more holds more (up to ``WRITER_QUEUE_SIZE``), and loses it.
   A machine so loaded that the writer never keeps up with 10 000 states/s for :data:`CATCH_S` fails
   the test, saying so (measured: at load averages of 12-15 on 2 cores it ran 3 s behind).
   Samples put after the SIGKILL, while no server runs, are not stored by design (docs/operations.md,
   "the server dies"): they are not loss by the kill, and not bounded.
4. From each UAV's first sample the restarted server stored on, every published sample is stored.
5. The loss is reported: the restarted server's ``skyring_telemetry_gaps_total`` equals the holes of S
   above the newest committed seq of every UAV (load and mission), which for the load UAVs is exactly
   ``|P - S|``; no out-of-order sample.
6. The mission resumes without re-assignment: ``mission.recovered`` with every UAV flying and none
   restarted or commanded, no ``mission.replanned`` / ``mission.aborted`` since the kill, still
   ``running`` in the same slot order, and the agent hosts applied no command since before the kill.

Figures (``RESILIENCE {json}``) with the machine's load average.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.integration.system.conftest import System, storage_worker_pid, wait_until
from tests.integration.system.conftest import system as system  # the fixture: every process stopped at the end
from tests.resilience.fleet import FLEET_STATES, HOSTS, UAVS, client_env, deployed_fleet, event_types
from tests.resilience.load import LoadProcess, load_ids
from tests.resilience.wal import WalTail

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

N_LOAD = 1000
RATE_HZ = 10.0
BATCH = 10_000
"""``SKYRING_WRITER_BATCH_SIZE`` (the default); batches end after 0.2 s (``WRITER_MAX_DELAY_S``) first."""
SERVE_ENV = {"SKYRING_WRITER_BATCH_SIZE": str(BATCH)}
TIME_SCALE = 1.0
"""Mission time runs at wall speed: the agents' 40 states/s add little to the load's 10 000."""
BEFORE_S = 4.0
"""Load published before the kill is tried (wall s)."""
AFTER_S = 3.0
"""Load published after the restarted server is ready and has recovered the mission (wall s)."""
MAX_TICKS = 1200
"""The publisher's bound (2 min at 10 Hz), far above what the test needs."""
CATCH_S = 30.0
"""How long the kill may wait to catch the writer mid-commit while it keeps up (wall s)."""
RETRY_GAP_S = 0.1
"""After a stop that did not catch it, the writer runs this long before the next one (wall s)."""
KEEP_UP_TICKS = 6
"""The writer keeps up when the newest load tick committed is at most this many ticks (0.6 s) behind
the publisher's: one batch filling (``WRITER_MAX_DELAY_S``, 0.2 s), one being committed, and a loaded
machine's slack; then it holds at most (6 + 1) x 1000 samples uncommitted, under one batch ``B``."""


def _metrics(system: System) -> dict[str, float]:
    """The unlabelled samples of ``/metrics``."""
    out = {}
    for line in httpx.get(system.base + "/metrics", timeout=5).text.splitlines():
        name, _, value = line.partition(" ")
        if name and not line.startswith("#") and "{" not in name:
            out[name] = float(value)
    return out


def _gone(pid: int) -> bool:
    """The process has exited (no entry, or a zombie nobody reaped yet)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


@dataclass
class Kill:
    """How the kill went: ``stop_ns`` (the last SIGSTOP) and ``kill_ns`` (SIGKILL), UNIX ns; ``frames``
    uncommitted in the WAL then; ``stops`` tried; ``lag_ticks``: the publisher's newest tick minus the
    newest load tick committed, seen at the freeze; ``top_seen``: the highest row id a reader saw committed then."""

    stop_ns: int
    kill_ns: int
    frames: int
    stops: int
    lag_ticks: int
    top_seen: int


def _committed_now(db_path: Path) -> tuple[int, int]:
    """What a reader sees committed now, read-only beside the writer: (highest row id, the seq — the
    tick — of the newest load row), both from the end of the primary key (cheap at any size)."""
    with sqlite3.connect(f"file:{db_path}?mode=ro", uri=True, timeout=0.5) as db:
        top = db.execute("SELECT coalesce(max(id), 0) FROM telemetry").fetchone()[0]
        newest = db.execute("SELECT seq FROM telemetry WHERE uav_id LIKE 'load-%' ORDER BY id DESC LIMIT 1").fetchone()
    db.close()
    return int(top), -1 if newest is None else int(newest[0])


STILL_S = 0.05
"""How long uncommitted WAL frames must stay put, the worker frozen, to be taken as its transaction."""


def _kill_mid_commit(server_pid: int, worker_pid: int, db_path: Path, load: LoadProcess) -> Kill:
    """SIGSTOP the worker as the WAL changes until one stop finds a transaction being written while the
    writer keeps up (lag at most :data:`KEEP_UP_TICKS`), at most :data:`CATCH_S`; then SIGKILL it and
    the station (module docstring). A failure on the way leaves the worker running (SIGCONT)."""
    wal = db_path.with_name(db_path.name + "-wal")
    tail = WalTail(wal)
    end = time.monotonic() + CATCH_S
    stops = 0
    seen = wal.stat().st_mtime_ns
    try:
        while True:
            now_ns = wal.stat().st_mtime_ns
            if now_ns == seen and time.monotonic() < end:
                time.sleep(0.001)
                continue
            stop_ns = time.time_ns()
            os.kill(worker_pid, signal.SIGSTOP)
            stops += 1
            frames = tail.uncommitted()
            if frames > 0:
                # the station writes to the same file (missions, events) and is not stopped: frames still
                # uncommitted a moment later are the frozen worker's (SQLite has one writer at a time)
                time.sleep(STILL_S)
                frames = tail.uncommitted() if tail.uncommitted() == frames else 0
            try:
                top, committed_tick = _committed_now(db_path)
            except sqlite3.OperationalError:  # frozen while holding a lock a reader needs (a WAL restart)
                top = committed_tick = -1
            lag = load.done()[-1]["tick"] - committed_tick
            if (frames > 0 and lag <= KEEP_UP_TICKS and top >= 0) or time.monotonic() >= end:
                break
            os.kill(worker_pid, signal.SIGCONT)
            time.sleep(RETRY_GAP_S)  # the writer runs free most of the time: the stops must not make it lag
            seen = wal.stat().st_mtime_ns
    except BaseException:
        os.kill(worker_pid, signal.SIGCONT)  # never leave it frozen for the teardown
        raise
    kill_ns = time.time_ns()
    os.kill(worker_pid, signal.SIGKILL)
    os.kill(server_pid, signal.SIGKILL)
    return Kill(stop_ns, kill_ns, frames, stops, lag, top)


def _read_store(path: Path) -> tuple[str, list[tuple[int, str, int, int]]]:
    """(``PRAGMA integrity_check``, every telemetry row's (id, uav_id, seq, received_ns)) by sqlite3."""
    with sqlite3.connect(path) as db:
        check = "; ".join(r[0] for r in db.execute("PRAGMA integrity_check"))
        rows = db.execute("SELECT id, uav_id, seq, received_ns FROM telemetry ORDER BY id").fetchall()
    db.close()
    return check, rows


def _newest(rows: list[tuple[int, str, int, int]]) -> dict[str, int]:
    """Per UAV, the seq of its last row by id (what a restarted ingest counts from)."""
    return {uav: seq for _, uav, seq, _ in rows}  # rows in id order: the last one wins


def _holes_above(seqs: dict[str, set[int]], floor: dict[str, int]) -> dict[str, int]:
    """Per UAV, the seqs missing between its ``floor`` (exclusive; its lowest seq when it has none)
    and its highest stored seq."""
    out = {}
    for uav, have in seqs.items():
        lo = floor[uav] + 1 if uav in floor else min(have)
        above = {s for s in have if s >= lo}
        out[uav] = (max(above) - lo + 1 - len(above)) if above else 0
    return out


def _mission_view(system: System, mid: str) -> tuple[str, list[str]]:
    m = system.api("GET", f"/api/v1/missions/{mid}")
    return m["state"], [u["uav_id"] for u in sorted(m["uavs"], key=lambda u: u["slot"])]


def test_a_server_killed_mid_commit_under_heavy_ingest_loses_at_most_a_batch_and_resumes_its_mission(
    system: System, tmp_path: Path, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    db_path = system.workdir / "skyring.db"
    load: LoadProcess | None = None
    # the test's own peer takes only the mission's states: decoding the load's would starve the server
    with deployed_fleet(system, tmp_path, time_scale=TIME_SCALE, serve_env=SERVE_ENV, watch=FLEET_STATES) as fleet:
        mid, watcher = fleet.mission_id, fleet.watcher
        try:
            state_before, slots_before = _mission_view(system, mid)
            commands_before = {h: watcher.host_stats(h)["commands"] for h in HOSTS}
            before_load = _metrics(system)
            load = LoadProcess(system.router, uavs=N_LOAD, rate_hz=RATE_HZ, max_ticks=MAX_TICKS)
            assert load.ready.wait(60), load.stderr()
            ingest = N_LOAD * RATE_HZ * BEFORE_S * 0.5
            storing = wait_until(lambda: _metrics(system)["skyring_telemetry_written_total"] >= ingest, 60)
            assert storing, load.done()[-1:]
            assert wait_until(lambda: len(load.done()) >= BEFORE_S * RATE_HZ, 30)
            before_kill = _metrics(system)

            server = system.procs["server"]
            worker = storage_worker_pid(server.pid)
            assert worker is not None
            kill = _kill_mid_commit(server.pid, worker, db_path, load)
            kill_ns = kill.kill_ns
            server.wait(timeout=10)
            assert wait_until(lambda: _gone(worker), 10, 0.02), f"storage worker {worker} outlived the kill"
            check_killed, committed = _read_store(db_path)  # C: what the writer had committed

            restart = time.monotonic()
            system.serve(client_env(system, SERVE_ENV))  # waits for /readyz 200
            ready_s = time.monotonic() - restart
            recovered = None
            if wait_until(lambda: "mission.recovered" in event_types(system, mid, kill_ns), 30, 0.1):
                recovered = event_types(system, mid, kill_ns)["mission.recovered"][0]
            recovered_s = time.monotonic() - restart
            time.sleep(AFTER_S)
            assert load.stop() == 0, load.stderr()
            ticks = load.done()
            last_tick = ticks[-1]["tick"]
            ids = load_ids(N_LOAD)

            def all_stored() -> bool:
                with sqlite3.connect(db_path) as db:
                    n = db.execute("SELECT count(*) FROM telemetry WHERE seq = ? AND uav_id LIKE 'load-%'",
                                   (last_tick,)).fetchone()[0]  # fmt: skip
                db.close()
                return bool(n == N_LOAD)

            assert wait_until(all_stored, 30, 0.2), "the restarted server did not store the last tick"
            time.sleep(1.0)  # a worker report (every 0.2 s) after the last sample
            after = _metrics(system)
            check_after, final = _read_store(db_path)
            events = event_types(system, mid, kill_ns)
            state_after, slots_after = _mission_view(system, mid)
            commands_after = {h: watcher.host_stats(h)["commands"] for h in HOSTS}
        finally:
            if load is not None:
                load.stop()

    c_keys = {(uav, seq) for _, uav, seq, _ in committed}
    s_keys = {(uav, seq) for _, uav, seq, _ in final}
    by_uav: dict[str, set[int]] = {}
    for _, uav, seq, _ in final:
        by_uav.setdefault(uav, set()).add(seq)
    newest_committed = _newest(committed)
    first_after = {u: min(s for s in by_uav[u] if s > newest_committed.get(u, -1)) for u in ids}
    began_before_kill = {t["tick"] for t in ticks if t["first_ns"] < kill_ns}
    missing = [(u, k) for k in range(last_tick + 1) for u in ids if (u, k) not in s_keys]
    lost_by_kill = [(u, k) for u, k in missing if k in began_before_kill]
    put_before_frozen = {t["tick"] for t in ticks if t["last_ns"] < kill.stop_ns}
    p_pre = {(u, k) for k in began_before_kill for u in ids}
    unstored_down = [(u, k) for u, k in missing if k not in began_before_kill and k < first_after[u]]
    after_resume = [(u, k) for u, k in missing if k >= first_after[u]]
    holes = _holes_above(by_uav, newest_committed)
    tick_ns = {t["tick"]: t["first_ns"] for t in ticks}
    stored_again_s = (min(tick_ns[k] for k in first_after.values()) - kill_ns) * 1e-9
    published = (last_tick + 1) * N_LOAD
    figures = {
        "fault": "server SIGKILL (station + storage worker) mid-commit",
        "load": {"uavs": N_LOAD, "rate_hz": RATE_HZ, "published": published, "ticks": last_tick + 1},
        "batch_size": BATCH,
        "mean_batch_rows_under_load": round(
            (before_kill["skyring_telemetry_written_total"] - before_load["skyring_telemetry_written_total"])
            / max(1.0, before_kill["skyring_telemetry_batches_total"] - before_load["skyring_telemetry_batches_total"])
        ),
        "queue_depth_before_kill": before_kill["skyring_telemetry_queue_depth"],
        "killed_mid_transaction": kill.frames > 0,
        "uncommitted_wal_frames": kill.frames,
        "sigstops_to_catch_it": kill.stops,
        "writer_lag_at_kill_ticks": kill.lag_ticks,
        "rows_before_kill": len(committed),
        "rows_after_restart": len(final),
        "lost_by_kill": len(lost_by_kill),
        "lost_by_kill_s_of_load": round(len(lost_by_kill) / (N_LOAD * RATE_HZ), 3),
        "lost_put_before_writer_frozen": sum(k in put_before_frozen for _, k in lost_by_kill),
        "frozen_to_kill_ms": round((kill_ns - kill.stop_ns) * 1e-6, 2),
        "unstored_while_down": len(unstored_down),
        "missing_after_resume": len(after_resume),
        "gaps_reported": after.get("skyring_telemetry_gaps_total"),
        "holes_above_committed": sum(holes.values()),
        "out_of_order": after.get("skyring_telemetry_out_of_order_total"),
        "restart_to_ready_s": round(ready_s, 3),
        "restart_to_recovered_s": round(recovered_s, 3),
        "kill_to_first_stored_again_s": round(stored_again_s, 3),
        "integrity": [check_killed, check_after],
        "uptime": os.getloadavg(),
    }
    resilience_report(figures)

    # 1. an intact store, each sample once
    assert check_killed == "ok" and check_after == "ok", (check_killed, check_after)
    assert len(s_keys) == len(final), "a (uav_id, seq) is stored twice"
    # 2. every committed row is still there, unchanged
    assert set(committed) <= set(final)
    assert kill.top_seen in {row[0] for row in committed}, kill  # what a reader saw committed at the freeze
    # 3. the kill lost what was not committed, nothing else: no more than one batch, each UAV's newest
    assert kill.frames > 0 and kill.lag_ticks <= KEEP_UP_TICKS, (
        f"in {CATCH_S:g} s ({kill.stops} stops) the writer was never caught mid-commit while keeping up: "
        f"{kill.frames} uncommitted WAL frames, {kill.lag_ticks} ticks behind"
    )
    assert c_keys, "nothing was committed before the kill"
    assert set(lost_by_kill) == p_pre - c_keys
    assert 0 < len(lost_by_kill) <= BATCH, len(lost_by_kill)
    assert all(k > newest_committed.get(u, -1) for u, k in lost_by_kill)
    # 4. from its first stored sample on, the restarted server stored every one
    assert after_resume == [], after_resume[:10]
    # 5. what is missing is reported by the gap counter
    load_holes = {u: holes[u] for u in ids}
    assert sum(load_holes.values()) == len(missing) == len(lost_by_kill) + len(unstored_down)
    assert after["skyring_telemetry_gaps_total"] == sum(holes.values()), (after, holes)
    assert after["skyring_telemetry_out_of_order_total"] == 0
    # 6. the mission resumed, nobody re-assigned
    assert recovered is not None, system.all_logs()
    detail = recovered["detail"]
    assert sorted(detail["flying"]) == UAVS and detail["restarted"] == [] and detail["results"] == {}, detail
    assert not events.get("mission.replanned") and not events.get("mission.aborted"), events
    assert (state_after, slots_after) == (state_before, slots_before) == ("running", slots_before)
    assert commands_after == commands_before
