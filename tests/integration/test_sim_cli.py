"""`skyring sim` end to end as a user runs it (DESIGN §8), checked against CONTROL_SPEC §12.

Reference figures (§12, independent implementation, RK4 dt = 0.05, k = 0.5, omega_max = 0.3):
chain 138.0 / 499.7 s, CCW ring 125.1 / 256.8 s, seed-numbered ring 140.2 / 649.8 s,
2-UAV moving target adaptive: T_hat -> (5, -3), steady radius error < 1 m.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

SKYRING = [sys.executable, "-m", "skyring.cli"]


def _run(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, COLUMNS="120")
    proc = subprocess.run([*SKYRING, *args], capture_output=True, text=True, timeout=600, env=env)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def _sim_json(*args: str) -> dict[str, Any]:
    proc = _run("sim", *args, "--json")
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout  # exactly one JSON object on stdout
    return dict(json.loads(lines[0]))


def _seed_ring_spec(tmp_path: Path) -> Path:
    from protocol.presets import load_preset

    d = json.loads(load_preset("paper-4uav-ring").model_dump_json())
    d["ordering"] = "as_listed"
    p = tmp_path / "seed-ring.json"
    p.write_text(json.dumps(d))
    return p


DESIGN_KEYS = {
    "converged",
    "radius_settle_s",
    "spacing_settle_s",
    "final_radius_error_max_m",
    "final_spacing_error_max_deg",
    "airspeed_range_mps",
    "turn_rate_max_abs_radps",
    "constraint_violations",
    "min_separation_m",
    "final_gaps_deg",
    "slot_order",
    "per_uav",
}


def test_chain_reference_figures() -> None:
    out = _sim_json("--preset", "paper-4uav-chain")
    assert set(out) == DESIGN_KEYS
    assert out["converged"] is True
    assert out["radius_settle_s"] == pytest.approx(138.0, abs=1.0)
    assert out["spacing_settle_s"] == pytest.approx(499.7, abs=1.0)
    assert out["airspeed_range_mps"] == pytest.approx([15.66, 23.56], abs=0.01)
    assert out["slot_order"] == ["uav-1", "uav-2", "uav-3", "uav-4"]
    assert out["constraint_violations"] == 0
    assert out["turn_rate_max_abs_radps"] == pytest.approx(0.3)
    assert out["final_gaps_deg"] == pytest.approx([90.0] * 4, abs=0.01)
    assert [u["estimate_mps"] for u in out["per_uav"]] == [[0.0, 0.0]] * 4


def test_ccw_ring_reference_figures() -> None:
    out = _sim_json("--preset", "paper-4uav-ring")
    assert out["radius_settle_s"] == pytest.approx(125.1, abs=1.0)
    assert out["spacing_settle_s"] == pytest.approx(256.8, abs=1.0)
    assert out["airspeed_range_mps"] == pytest.approx([18.58, 21.41], abs=0.01)
    assert out["slot_order"] == ["uav-1", "uav-3", "uav-2", "uav-4"]
    assert out["final_gaps_deg"] == pytest.approx([90.0] * 4, abs=1e-3)


def test_seed_numbered_ring_converges_to_90_degree_gaps(tmp_path: Path) -> None:
    """The wrong-wrapping regression (§9.2): re-wrapped gaps would collapse or pair at 180 deg."""
    out = _sim_json(str(_seed_ring_spec(tmp_path)))
    assert out["radius_settle_s"] == pytest.approx(140.2, abs=1.0)
    assert out["spacing_settle_s"] == pytest.approx(649.8, abs=1.0)
    assert out["airspeed_range_mps"] == pytest.approx([16.99, 23.31], abs=0.01)
    assert out["final_gaps_deg"] == pytest.approx([90.0] * 4, abs=0.05)  # still closing at 1000 s
    # non-CCW ring order: UAVs overtake each other on the circle to reach index order (§9.2),
    # passing almost through each other horizontally (the preset layers altitudes, §11.12)
    assert out["min_separation_m"] < 5.0


def test_moving_target_adaptive_reference_figures() -> None:
    out = _sim_json("--preset", "paper-2uav-moving")
    for u in out["per_uav"]:
        assert u["estimate_mps"] == pytest.approx([5.0, -3.0], abs=0.01)
        assert abs(u["final_radius_m"] - 300.0) < 1.0
    assert out["radius_settle_s"] == pytest.approx(272.0, abs=1.5)
    assert out["spacing_settle_s"] == pytest.approx(253.0, abs=1.5)
    assert out["final_radius_error_max_m"] < 1.0
    assert out["airspeed_range_mps"] == pytest.approx([11.9, 26.3], abs=0.05)
    assert out["final_gaps_deg"] == pytest.approx([180.0, 180.0], abs=1e-3)


def test_monte_carlo_summary() -> None:
    proc = _run(
        "sim", "--preset", "paper-4uav-ring", "--monte-carlo", "6", "--seed", "3", "--duration", "600", "--json"
    )
    out = json.loads(proc.stdout)
    assert set(out) == {"runs", "converged_fraction", "radius_settle_s", "spacing_settle_s", "min_separation_m"}
    assert out["runs"] == 6
    assert 0.0 <= out["converged_fraction"] <= 1.0
    for key in ("radius_settle_s", "spacing_settle_s", "min_separation_m"):
        assert set(out[key]) == {"p50", "p90", "max"}
    assert out["radius_settle_s"]["p50"] is not None
    assert out["radius_settle_s"]["p50"] <= out["radius_settle_s"]["max"]
    # run 0 is the spec itself, so the ring settles no later than its reference time in at least one run
    assert out["converged_fraction"] >= 1 / 6


def _fails(*args: str, stdin_file: Path | None = None) -> str:
    proc = _run("sim", *args, check=False)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_infeasible_spec_exits_2_naming_the_condition(tmp_path: Path) -> None:
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"uavs": [{"id": "a", "position_m": [500, 0]}], "airspeed_max_mps": 22.0}))
    line = _fails(str(p))
    assert "nominal_airspeed_mps + airspeed_delta_max_mps <= airspeed_max_mps" in line
    assert "25.0 > 22.0" in line


def test_malformed_json_and_unknown_fields(tmp_path: Path) -> None:
    p = tmp_path / "broken.json"
    p.write_text('{"uavs": [')
    assert "Invalid JSON" in _fails(str(p)) or "EOF" in _fails(str(p))
    p.write_text(json.dumps({"uavs": [{"id": "a", "position_m": [500, 0], "colour": "red"}]}))
    assert _fails(str(p)).startswith("skyring sim: error: uavs.0.colour: Extra inputs are not permitted")
    p.write_text(json.dumps({"uavs": [{"id": "a", "position_m": [500, "x"]}]}))
    assert "uavs.0.position_m.1" in _fails(str(p))


def test_bad_flags_exit_2() -> None:
    assert "--dt" in _fails("--preset", "single-uav-800", "--dt", "nan")
    assert "--duration" in _fails("--preset", "single-uav-800", "--duration", "-5")
    assert "cannot read" in _fails("/nonexistent/spec.json")
    assert "invalid choice" in _fails("--preset", "nope")


def test_no_spec_gives_usage_error() -> None:
    proc = _run("sim", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_human_output_and_warnings_on_stderr() -> None:
    proc = _run("sim", "--preset", "paper-2uav-moving", "--duration", "50")
    assert "alpha_max" in proc.stderr  # §8 sufficient condition fails: a warning
    assert "radius_settle_s" in proc.stdout
