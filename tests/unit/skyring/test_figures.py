"""``skyring.figures.write_outputs``: the files of ``skyring sim --out DIR`` (DESIGN §8).

Short runs of two shipped presets: ``single-uav-800`` (one UAV, stationary target, no estimator)
and ``paper-2uav-moving`` (CONTROL_SPEC §12 (d): chain of two, moving target, wind, adaptive).
"""

from __future__ import annotations

import csv
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from protocol.presets import load_preset
from skyring.figures import CSV_COLUMNS, write_outputs
from skyring.offline import SpecRun, simulate_spec

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EXPECTED_HEADER = (
    "t_s,uav_id,slot,x_m,y_m,heading_rad,airspeed_mps,turn_rate_radps,range_m,bearing_rad,"
    "radius_error_m,spacing_error_rad,estimate_x_mps,estimate_y_mps,target_x_m,target_y_m"
)
FLOAT_COLUMNS = (
    "x_m",
    "y_m",
    "heading_rad",
    "airspeed_mps",
    "turn_rate_radps",
    "range_m",
    "bearing_rad",
    "estimate_x_mps",
    "estimate_y_mps",
)


@pytest.fixture(scope="module")
def single_run() -> SpecRun:
    return simulate_spec(load_preset("single-uav-800"), duration_s=60.0, dt_s=0.1)


@pytest.fixture(scope="module")
def moving_run() -> SpecRun:
    return simulate_spec(load_preset("paper-2uav-moving"), duration_s=60.0, dt_s=0.1)


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) in px from the IHDR chunk, after checking the PNG signature."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR", f"{path.name}: first chunk is not IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def read_csv(path: Path) -> tuple[str, list[dict[str, str]]]:
    with open(path, newline="", encoding="utf-8") as fh:
        header = fh.readline().rstrip("\n")
        fh.seek(0)
        rows = list(csv.DictReader(fh))
    return header, rows


def assert_pngs(paths: list[Path], names: set[str]) -> None:
    pngs = {p.name: p for p in paths if p.suffix == ".png"}
    assert set(pngs) == names
    for p in pngs.values():
        assert p.is_file() and p.stat().st_size > 0
        w, h = png_size(p)
        assert w >= 600 and h >= 600, f"{p.name}: {w}x{h} px is too small for a paper figure"


def assert_csv_matches(res: SpecRun, path: Path) -> list[dict[str, str]]:
    s = res.series
    assert s is not None
    T, n = s.x_m.shape
    header, rows = read_csv(path)
    assert header == EXPECTED_HEADER
    assert tuple(header.split(",")) == CSV_COLUMNS
    assert len(rows) == T * n
    for name in FLOAT_COLUMNS:
        got = np.array([float(r[name]) for r in rows]).reshape(T, n)
        np.testing.assert_allclose(got, getattr(s, name), rtol=1e-9, atol=0.0, err_msg=name)
    t = np.array([float(r["t_s"]) for r in rows]).reshape(T, n)
    np.testing.assert_allclose(t, np.repeat(s.t_s[:, None], n, axis=1), rtol=1e-9, atol=0.0)
    for name, ref in (("target_x_m", s.target_x_m), ("target_y_m", s.target_y_m)):
        got = np.array([float(r[name]) for r in rows]).reshape(T, n)
        np.testing.assert_allclose(got, np.repeat(ref[:, None], n, axis=1), rtol=1e-9, atol=0.0, err_msg=name)
    radius_error = np.array([float(r["radius_error_m"]) for r in rows]).reshape(T, n)
    np.testing.assert_allclose(radius_error, s.range_m - res.spec.standoff_radius_m, rtol=1e-9, atol=1e-9)
    assert [r["uav_id"] for r in rows[:n]] == res.slot_ids
    assert [int(r["slot"]) for r in rows[:n]] == list(range(1, n + 1))
    assert [r["uav_id"] for r in rows] == res.slot_ids * T
    return rows


def test_single_uav_outputs(single_run: SpecRun, tmp_path: Path) -> None:
    out = tmp_path / "nested" / "single"  # created, parents included
    written = write_outputs(single_run, out)
    assert all(p.parent == out and p.is_file() for p in written)
    assert written[-1].name == "timeseries.csv"
    # n = 1: no spacing figure; not adaptive: no estimates figure
    assert_pngs(written, {"trajectories.png", "radius_error.png", "commands.png"})
    rows = assert_csv_matches(single_run, out / "timeseries.csv")
    assert all(r["spacing_error_rad"] == "" for r in rows)  # a lone UAV is its own (chain) leader


def test_moving_target_adaptive_outputs(moving_run: SpecRun, tmp_path: Path) -> None:
    written = write_outputs(moving_run, tmp_path)
    names = {"trajectories.png", "radius_error.png", "spacing_error.png", "commands.png", "estimates.png"}
    assert_pngs(written, names)
    rows = assert_csv_matches(moving_run, tmp_path / "timeseries.csv")
    s = moving_run.series
    assert s is not None
    n = s.x_m.shape[1]
    assert moving_run.spec.architecture == "chain" and n == 2
    # chain: e_1 belongs to follower slot 1, the leader (slot n) has no error signal
    follower = np.array([float(r["spacing_error_rad"]) for r in rows if r["slot"] == "1"])
    np.testing.assert_allclose(follower, s.spacing_error_rad[:, 0], rtol=1e-9, atol=0.0)
    assert all(r["spacing_error_rad"] == "" for r in rows if r["slot"] == str(n))
    # the target moves, so the target columns are not constant
    assert not math.isclose(float(rows[0]["target_x_m"]), float(rows[-1]["target_x_m"]))


def test_rerun_overwrites_and_returns_same_files(single_run: SpecRun, tmp_path: Path) -> None:
    first = write_outputs(single_run, tmp_path)
    second = write_outputs(single_run, tmp_path)
    assert first == second
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in first)


def test_unrecorded_run_is_rejected(tmp_path: Path) -> None:
    res = simulate_spec(load_preset("single-uav-800"), duration_s=1.0, dt_s=0.1, record=False)
    with pytest.raises(ValueError, match="record"):
        write_outputs(res, tmp_path)
