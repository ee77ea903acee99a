"""Benchmark of ``skyring serve`` start-up (issue 16 target 6). Prints one JSON object.

Starts ``skyring serve`` as a user would (embedded Zenoh router on a free loopback port, a new
SQLite file, one admin token, the default authenticated bus) ``--runs`` times, one after the
other, and times from spawning the process to: its first log line (the interpreter and imports),
``Application startup complete`` (migrations, the storage worker, the bus), and the first 200
of ``/readyz``, polled every 20 ms. Each run is stopped with SIGTERM before the next one. Reports
the median and worst of the runs beside the machine's calibration (bench/calibrate.py) and
whether the target (``/readyz`` within 3 s on an idle machine) held at the median and worst.

    python bench/startup.py [--runs 5]

Not a test: start-up time moves with the machine's load (docs/capacity.md has dated figures).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from datetime import UTC, datetime
from pathlib import Path

from calibrate import calibration  # bench/calibrate.py (this script's directory is on sys.path)

TOKEN = "skyring-bench-admin-0123456789abcdef"
TARGET_READY_S = 3.0
COMPLETE = b"Application startup complete"


def _free_port() -> int:
    from protocol.zenoh_config import free_loopback_port

    return free_loopback_port()


def one_run(workdir: Path, timeout_s: float = 60.0) -> dict[str, float]:
    """Seconds from spawn to the first log line, to startup complete and to ``/readyz`` 200."""
    http, zport = _free_port(), _free_port()
    env = {
        **os.environ,
        "SKYRING_ADMIN_TOKEN": TOKEN,
        "SKYRING_DATABASE_URL": f"sqlite:///{workdir / 'skyring.db'}",
        "PYTHONUNBUFFERED": "1",
    }
    env.pop("SKYRING_ZENOH_AUTH", None)  # the default a user gets: the authenticated bus
    argv = [sys.executable, "-m", "skyring.cli", "serve", "--port", str(http),
            "--zenoh-listen", f"tcp/127.0.0.1:{zport}"]  # fmt: skip
    marks: dict[str, float] = {}
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, cwd=workdir)

    def read_log() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            now = time.monotonic() - t0
            marks.setdefault("first_log_line_s", now)
            if COMPLETE in line:
                marks.setdefault("startup_complete_s", now)

    reader = threading.Thread(target=read_log, daemon=True)
    reader.start()
    try:
        url = f"http://127.0.0.1:{http}/readyz"
        while time.monotonic() - t0 < timeout_s:
            if proc.poll() is not None:
                raise RuntimeError(f"skyring serve exited with {proc.returncode}")
            try:
                with urllib.request.urlopen(url, timeout=1.0) as r:
                    if r.status == 200:
                        marks["readyz_200_s"] = time.monotonic() - t0
                        break
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.02)
        else:
            raise RuntimeError(f"/readyz not 200 within {timeout_s} s")
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        reader.join(timeout=5)
    return {k: round(v, 3) for k, v in marks.items()}


def _stats(values: list[float]) -> dict[str, float]:
    return {"median": round(statistics.median(values), 3), "worst": round(max(values), 3), "n": len(values)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="start-ups, one after the other (1-20)")
    args = ap.parse_args(argv)
    if not 1 <= args.runs <= 20:
        ap.error("--runs must be in [1, 20]")
    before = calibration()
    runs = []
    for _ in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="skyring-startup-") as tmp:
            runs.append(one_run(Path(tmp)))
    keys = ("first_log_line_s", "startup_complete_s", "readyz_200_s")
    out = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "cpus": os.cpu_count(),
        "calibration": {"before": before, "after": calibration()},
        "runs": runs,
        **{k: _stats([r[k] for r in runs if k in r]) for k in keys},
    }
    ready = out["readyz_200_s"]
    out["target_readyz_s"] = TARGET_READY_S
    out["meets_target"] = {"median": ready["median"] <= TARGET_READY_S, "worst": ready["worst"] <= TARGET_READY_S}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
