"""The telemetry storage process seen from the ground station: start, counters, restart, stop.

:class:`StorageProcess` runs :mod:`server.ingest.worker` as a child process (``sys.executable
-m server.ingest.worker``), reads its report lines on a thread, and exposes the latest counters.
Counters stay monotonic across a restart of the worker: those of previous workers are added
to the current one's. Its stdin is a pipe the worker watches, so it never outlives the
ground station, even after a SIGKILL of the parent.

With ``on_states`` the worker also relays the states it decodes (:mod:`server.ingest.relay`) on a
pipe of its own (``--relay-fd``); a reader thread per worker hands every batch to ``on_states``,
and :attr:`StorageProcess.feeding` says whether that feed can be trusted now. The ground station
sees it as a state source (:class:`server.ingest.source.RelayedIngest`).

The worker judges every state's plausibility once (:mod:`server.ingest.gate_link`): :meth:`StorageProcess.set_limits`
tells it the followed missions' limits (and tells a restarted worker again), and
:meth:`StorageProcess.take_quarantined` hands over the quarantine notes of its reports.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, BinaryIO, Final

from protocol import UavState
from protocol.plausible import KINDS, ImplausibleKind, PlausibilityLimits
from protocol.zenoh_config import endpoint_address
from server.ingest.gate_link import limits_line, merge_notes, parse_notes
from server.ingest.relay import RelayError, read_frames
from server.store.outage import OUTAGE_COUNTERS, OUTAGE_GAUGES

__all__ = [
    "COUNTER_KEYS",
    "FEED_GRACE_S",
    "FEED_REPORT_AGE_S",
    "StorageProcess",
    "router_endpoint_for",
    "telemetry_counters",
]

log = logging.getLogger("skyring.server.storage")

COUNTER_KEYS: Final = (
    "received",
    "decoded",
    "written",
    "dropped",
    "malformed",
    "gaps",
    "out_of_order",
    "batches",
    "write_errors",
    *(f"quarantined_{k}" for k in KINDS),
    "plausible_restarts",
    *OUTAGE_COUNTERS,
)
"""Monotonic counters summed over worker restarts; the rest (queue depth, lag) are the current worker's."""
FEED_REPORT_AGE_S: Final = 1.0
"""A worker silent longer than this (it reports every 0.2 s) is not trusted to relay states."""
FEED_GRACE_S: Final = 1.0
"""A new worker that has relayed nothing is trusted after this long (its subscriber is routed by then)."""


def telemetry_counters(report: Mapping[str, Any], base: Mapping[str, float] | None = None) -> dict[str, float]:
    """The telemetry counters of ``/metrics`` from an ingest report (:func:`server.ingest.states.ingest_report`,
    a worker's report line): :data:`COUNTER_KEYS` plus ``base`` (those of previous workers), then
    ``queue_depth``, ``queue_maxsize``, ``max_lag_s`` and the writer's outage gauges (0 until known)."""
    out = {k: (base[k] if base is not None else 0.0) + float(report.get(k, 0)) for k in COUNTER_KEYS}
    out["queue_depth"] = float(report.get("queue_depth", 0))
    out["queue_maxsize"] = float(report.get("queue_maxsize", 0))
    lag = float(report.get("max_lag_s", 0.0))
    out["max_lag_s"] = lag if math.isfinite(lag) else 0.0
    out.update({k: float(report.get(k, 0)) for k in OUTAGE_GAUGES})
    return out


def router_endpoint_for(listen: Sequence[str]) -> str | None:
    """An endpoint a local client can connect to for a router listening on ``listen`` (None if unknown).

    ``tcp/0.0.0.0:7447`` → ``tcp/127.0.0.1:7447``; a port 0 (chosen by the OS) cannot be known."""
    for ep in listen:
        address = endpoint_address(ep)
        if address is None or address[2] == 0:
            continue
        proto, host, port = address
        if host in ("0.0.0.0", "::"):
            host = "127.0.0.1" if host == "0.0.0.0" else "::1"
        return f"{proto}/[{host}]:{port}" if ":" in host else f"{proto}/{host}:{port}"
    return None


class StorageProcess:
    """One storage worker at a time (module docstring)."""

    def __init__(
        self,
        *,
        database_url: str,
        prefix: str,
        connect: Sequence[str] = (),
        zenoh_config: Path | None = None,
        credentials: Path | None = None,
        own_zid: bool = True,
        batch_size: int = 10_000,
        max_delay_s: float = 0.2,
        queue_size: int = 100_000,
        report_s: float = 0.2,
        gate: bool = True,
        on_states: Callable[[list[UavState]], None] | None = None,
    ) -> None:
        self.on_states = on_states
        """Called on the relay reader thread with every batch of relayed states (None: no relay)."""
        self.argv = [sys.executable, "-m", "server.ingest.worker", "--database-url", database_url, "--prefix", prefix]
        for ep in connect:
            self.argv += ["--connect", ep]
        if zenoh_config is not None:
            self.argv += ["--zenoh-config", str(zenoh_config)]
        # the path of the worker's bus credentials, never the secret (docs/operations.md)
        self.argv += ["--credentials", str(credentials)] if credentials is not None else ["--insecure-bus"]
        if credentials is not None and not own_zid:
            self.argv.append("--no-own-zid")
        self.argv += ["--batch-size", str(batch_size), "--max-delay-s", str(max_delay_s)]
        self.argv += ["--queue-size", str(queue_size), "--report-s", str(report_s)]
        if not gate:
            self.argv.append("--no-gate")
        self._lock = threading.Lock()
        self._proc: subprocess.Popen[bytes] | None = None
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()
        self._latest: dict[str, Any] = {}
        self._latest_mono_s = 0.0
        self._fed_until_mono_s = 0.0
        self._ready_mono_s = 0.0
        self._relayed_frames = 0
        """Relay frames of the current worker."""
        self._base = dict.fromkeys(COUNTER_KEYS, 0.0)
        self._stopping = False
        self.restarts = 0
        self._limits_line: bytes | None = None
        """The newest limits sent (None: none yet; the worker judges with the fleet's)."""
        self._notes: dict[str, tuple[int, ImplausibleKind]] = {}
        self._hold_w: int | None = None
        """The write end of a held worker's hold pipe (None: not held)."""

    # -- lifetime ---------------------------------------------------------------------------
    def start(self, timeout_s: float = 30.0, *, wait: bool = True, hold: bool = False) -> None:
        """Start the worker; with ``wait``, until its subscriber is declared (RuntimeError if it is not).

        Without ``wait`` it returns at once (the ground station's start is not delayed by the
        worker's imports); :attr:`ready` tells when samples are being stored. With ``hold`` (no
        ``wait``) the worker does its imports, then waits for :meth:`release` before it opens the
        store and the bus: spawned before the store is migrated, its imports overlap the station's
        start (issue 16 target 6)."""
        if hold and wait:
            raise ValueError("a held worker cannot be waited for: release() it, then wait for ready")
        self._ready.clear()
        argv = list(self.argv)
        pass_fds: list[int] = []
        relay_r = relay_w = hold_r = hold_w = None
        if self.on_states is not None:
            relay_r, relay_w = os.pipe()  # the worker's RelaySender widens it
            argv += ["--relay-fd", str(relay_w)]
            pass_fds.append(relay_w)
        if hold:
            hold_r, hold_w = os.pipe()
            argv += ["--hold-fd", str(hold_r)]
            pass_fds.append(hold_r)
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=pass_fds)
        except BaseException:
            for fd in (relay_r, hold_w):
                if fd is not None:
                    os.close(fd)
            raise
        finally:
            for fd in (relay_w, hold_r):
                if fd is not None:
                    os.close(fd)  # the child holds them now: its exit ends our reading
        self._close_hold()
        self._hold_w = hold_w
        assert proc.stdout is not None
        reader = threading.Thread(target=self._read, args=(proc.stdout,), name="skyring-storage-reports", daemon=True)
        with self._lock:
            self._proc, self._reader = proc, reader
            self._send_locked(self._limits_line)  # a restarted worker judges as the last one did
            self._latest_mono_s = 0.0
            self._ready_mono_s = 0.0
            self._relayed_frames = 0
        reader.start()
        if relay_r is not None:
            threading.Thread(
                target=self._read_relay, args=(proc, os.fdopen(relay_r, "rb", buffering=2**20)),
                name="skyring-storage-relay", daemon=True,
            ).start()  # fmt: skip
        if not wait:
            return
        end = time.monotonic() + timeout_s
        while not self._ready.wait(0.05):
            if proc.poll() is not None:
                raise RuntimeError(f"the storage worker exited with status {proc.returncode} before it was ready")
            if time.monotonic() > end:
                proc.kill()
                raise RuntimeError(f"the storage worker was not ready after {timeout_s:g} s")

    @property
    def held(self) -> bool:
        """The worker was started with ``hold`` and not released yet."""
        return self._hold_w is not None

    def release(self) -> None:
        """Let a held worker open the store and the bus (a no-op if it is not held)."""
        fd, self._hold_w = self._hold_w, None
        if fd is None:
            return
        try:
            os.write(fd, b"\n")
        except OSError:  # it died while held: check() restarts it
            log.warning("the held storage worker could not be released (it exited)")
        finally:
            os.close(fd)

    def _close_hold(self) -> None:
        fd, self._hold_w = self._hold_w, None
        if fd is not None:
            os.close(fd)  # a held worker reads the end of the pipe and exits with status 0

    def check(self) -> bool:
        """Restart the worker if it died (call it periodically); True when it was restarted."""
        with self._lock:
            proc = self._proc
        if self._stopping or proc is None or proc.poll() is None:
            return False
        if proc.returncode == 0:  # it was told to stop: at a shutdown, by the signal sent to the whole process group
            log.info("the storage worker stopped (status 0); restarting it unless the station is stopping")
        else:
            log.error("the storage worker exited with status %s; restarting it", proc.returncode)
        self._fold()
        self.restarts += 1
        try:
            self.start(wait=False)
        except (RuntimeError, OSError):
            log.exception("restarting the storage worker failed (retried at the next check)")
        return True

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGTERM: the worker writes what it has queued, reports once more and exits."""
        self._stopping = True
        with self._lock:
            proc, reader = self._proc, self._reader
        held = self.held
        self._close_hold()
        if proc is None:
            return
        if held:  # it exits by itself on the closed pipe, having opened nothing
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=timeout_s)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                log.error("the storage worker did not stop in %g s; killed", timeout_s)
                proc.kill()
                proc.wait()
        if reader is not None:
            reader.join(5.0)
        if proc.stdin is not None:
            proc.stdin.close()

    @property
    def ready(self) -> bool:
        """The current worker has declared its subscriber (samples are being stored)."""
        return self._ready.is_set()

    @property
    def alive(self) -> bool:
        with self._lock:
            return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        with self._lock:
            return self._proc.pid if self._proc is not None else None

    @property
    def feeding(self) -> bool:
        """Whether relayed states can be trusted to arrive now: the worker is running and ready, it
        reported within :data:`FEED_REPORT_AGE_S`, its session reaches the Zenoh network, and it has
        relayed states already or been ready for :data:`FEED_GRACE_S` (a new subscriber may take a
        moment to be routed samples; after that, silence is the fleet's). While it is not, silence
        is no news about the fleet (:meth:`FleetRegistry.set_hearing
        <server.fleet.registry.FleetRegistry.set_hearing>`)."""
        now = time.monotonic()
        with self._lock:
            linked = bool(self._latest.get("linked", False))
            fresh = self._latest_mono_s > 0 and now - self._latest_mono_s <= FEED_REPORT_AGE_S
            running = self._proc is not None and self._proc.poll() is None
            flowing = self._relayed_frames > 0 or (self._ready_mono_s > 0 and now - self._ready_mono_s >= FEED_GRACE_S)
        return running and self._ready.is_set() and fresh and linked and flowing

    @property
    def fed_until_mono_s(self) -> float:
        """Monotonic time of the last report of a linked worker: since then, for all we know, states
        may have stopped (a dead worker is noticed only at the next check)."""
        with self._lock:
            return self._fed_until_mono_s

    def report_age_s(self) -> float:
        """Seconds since the last report line."""
        with self._lock:
            return time.monotonic() - self._latest_mono_s if self._latest_mono_s else float("inf")

    # -- plausibility ----------------------------------------------------------------------
    def set_limits(self, by_mission: Mapping[str, PlausibilityLimits]) -> None:
        """Have the worker judge these missions' states with their limits (every other: the fleet's)."""
        line = limits_line(by_mission)
        with self._lock:
            self._limits_line = line
            self._send_locked(line)

    def _send_locked(self, line: bytes | None) -> None:
        proc = self._proc
        if line is None or proc is None or proc.stdin is None or proc.poll() is not None:
            return
        try:
            proc.stdin.write(line)
            proc.stdin.flush()
        except (BrokenPipeError, ValueError, OSError):  # it is dying: the next one is told at its start
            log.warning("the storage worker could not be told the missions' limits (it is exiting)")

    def take_quarantined(self) -> dict[str, tuple[int, ImplausibleKind]]:
        """Per UAV, the states the worker quarantined since the last call, and the kind of the last one."""
        with self._lock:
            notes, self._notes = self._notes, {}
        return notes

    # -- counters ---------------------------------------------------------------------------
    def counters(self) -> dict[str, float]:
        """The latest counters, summed over restarts (module docstring)."""
        with self._lock:
            latest = dict(self._latest)
            base = dict(self._base)
        return telemetry_counters(latest, base)

    def _fold(self) -> None:
        with self._lock:
            for k in COUNTER_KEYS:
                self._base[k] += float(self._latest.get(k, 0))
            self._latest = {}

    def _read_relay(self, proc: subprocess.Popen[bytes], stream: BinaryIO) -> None:
        """Relay reader thread of one worker: every frame to :attr:`on_states` until the worker's end."""
        on_states = self.on_states
        assert on_states is not None

        def deliver(states: list[UavState]) -> None:
            with self._lock:
                if self._proc is proc:
                    self._relayed_frames += 1
            try:
                on_states(states)
            except Exception:  # a consumer's bug must not stop the feed
                log.exception("relayed states: consumer failed")

        with stream:
            try:
                read_frames(stream, deliver)
            except (RelayError, OSError) as e:
                if proc.poll() is None:
                    log.error("storage worker relay broken (%s); restarting the worker", e)
                    proc.kill()

    def _read(self, stream: IO[bytes]) -> None:
        for raw in stream:
            try:
                line = json.loads(raw)
            except ValueError:
                log.warning("storage worker: unreadable report %r", raw[:200])
                continue
            if not isinstance(line, dict):
                continue
            if line.get("ready"):
                with self._lock:
                    self._ready_mono_s = time.monotonic()
                self._ready.set()
                continue
            notes = parse_notes(line.pop("quarantined_uavs", None))
            with self._lock:
                merge_notes(self._notes, notes)
                self._latest = line
                self._latest_mono_s = time.monotonic()
                if line.get("linked"):
                    self._fed_until_mono_s = self._latest_mono_s
