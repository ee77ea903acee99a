"""bench/baseline.py's accounting (issue 16 target 1) and bench/pipeline.py's offered shapes: the
baseline's cost is its server and router per state published, the station's its server and storage
worker per state sent, and a burst publisher sends every UAV once a period, back to back."""

from __future__ import annotations

import json
import stat
from pathlib import Path
from types import ModuleType

import pytest


def _fake_run_sh(folder: Path, runs: list[dict[str, float]], *, status: int = 0) -> Path:
    """A run.sh that prints what the real one does: a line per run, then the summary object."""
    summary = {"baseline": "minimal pipeline", "results": {"2000x10": runs}}
    script = folder / "run.sh"
    script.write_text(
        "#!/bin/bash\n"
        + "".join(f"echo '2000 10 {json.dumps(r)}'\n" for r in runs)
        + f"echo '{json.dumps(summary)}'\nexit {status}\n"
    )
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return folder


def _run(srv: float, router: float, rate: float, lost: int = 0) -> dict[str, float]:
    return {"srv_cpu_pct": srv, "router_cpu_pct": router, "pub_rate": rate, "lost": lost}


def test_the_baseline_costs_its_server_and_router_per_state_published(baseline: ModuleType, tmp_path: Path) -> None:
    folder = _fake_run_sh(tmp_path, [_run(24.0, 6.0, 20_000.0), _run(22.0, 6.0, 20_000.0)])
    got = baseline.baseline_run(folder, 2000)
    # 0.30 core / 20 000 states/s = 15 us; 0.28 core = 14 us; their mean 14.5
    assert got["runs_us_per_state"] == [15.0, 14.0]
    assert got["us_per_state"] == pytest.approx(14.5)
    assert got["core"] == [0.3, 0.28]


def test_a_baseline_that_lost_states_or_failed_is_an_error(baseline: ModuleType, tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="lost 7"):
        baseline.baseline_run(_fake_run_sh(tmp_path, [_run(24.0, 6.0, 20_000.0, lost=7)]), 2000)
    with pytest.raises(RuntimeError, match="exited 3"):
        baseline.baseline_run(_fake_run_sh(tmp_path, [_run(24.0, 6.0, 20_000.0)], status=3), 2000)


def test_the_station_costs_its_server_and_worker_and_a_lossy_run_is_invalid(
    baseline: ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    row = {
        "lost": 0, "dropped": 0, "sent_per_s": 20_000, "ingest_max_lag_s": 0.4, "websocket": {"latency_ms_p99": 50.0},
        "cpu_share_of_one_core": {"server": 0.25, "server/child-0": 0.29, "publisher-0": 0.14, "bench": 0.06},
    }  # fmt: skip
    asked: list[dict[str, object]] = []
    monkeypatch.setattr(baseline, "run_server", lambda *a, **k: asked.append(k) or row)
    got = baseline.station_run(20_000, 15.0, "burst", ws_clients=1)
    assert got["us_per_state"] == pytest.approx(27.0)  # 0.54 core / 20 000 states/s
    assert got["invalid"] is None
    assert asked[-1] == {"shape": "burst", "extra_ws": 0}
    monkeypatch.setattr(baseline, "run_server", lambda *a, **k: row | {"lost": 2})
    assert baseline.station_run(20_000, 15.0, "burst", ws_clients=1)["invalid"] == "lost 2, dropped 0"


def test_ten_clients_as_the_baseline_has_and_one_that_got_nothing_is_invalid(
    baseline: ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    row = {
        "lost": 0, "dropped": 0, "sent_per_s": 20_000, "ingest_max_lag_s": 0.4, "websocket": {"latency_ms_p99": 50.0},
        "cpu_share_of_one_core": {"server": 0.3, "server/child-0": 0.3, "ws-counter": 0.05},
        "extra_websockets": {"clients": 9, "frames": 1300, "bytes": 10**9, "min_client_frames": 140, "errors": []},
    }  # fmt: skip
    asked: list[dict[str, object]] = []
    monkeypatch.setattr(baseline, "run_server", lambda *a, **k: asked.append(k) or row)
    got = baseline.station_run(20_000, 15.0, "burst")
    assert asked[-1]["extra_ws"] == 9 and got["invalid"] is None
    assert got["us_per_state"] == pytest.approx(30.0)  # the counting clients' process is not the station
    starved = row | {"extra_websockets": {**row["extra_websockets"], "min_client_frames": 0}}  # type: ignore[dict-item]
    monkeypatch.setattr(baseline, "run_server", lambda *a, **k: starved)
    assert "got no frame" in str(baseline.station_run(20_000, 15.0, "burst")["invalid"])


def test_a_burst_publisher_sends_every_uav_at_each_period_start(pipeline: ModuleType) -> None:
    # 2000 UAVs at 20 000/s: a period of 0.1 s; the whole fleet at 0, again at 0.1, ...
    due = [pipeline.due_count(t, 20_000.0, 2000, 6000, "burst") for t in (0.0, 0.05, 0.0999, 0.1, 0.25, 9.0)]
    assert due == [2000, 2000, 2000, 4000, 6000, 6000]


def test_an_even_publisher_sends_one_state_every_1_over_rate(pipeline: ModuleType) -> None:
    due = [pipeline.due_count(t, 20_000.0, 2000, 6000, "even") for t in (0.0, 0.00005, 0.001, 0.1, 9.0)]
    assert due == [1, 2, 21, 2001, 6000]
    with pytest.raises(ValueError, match="unknown shape"):
        pipeline.due_count(0.0, 1.0, 1, 1, "poisson")
