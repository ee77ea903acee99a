"""bench/pipeline.py's accounting (issue 16 target 5): a missing count fails the run, never
counts as 0; the full-mode target includes zero missed ticks; every row carries the date and the
machine's calibration (bench/calibrate.py)."""

from __future__ import annotations

from types import ModuleType

import pytest


def test_a_missing_count_fails_and_names_every_process_without_one(pipeline: ModuleType) -> None:
    with pytest.raises(pipeline.MissingCount, match="no published count from host-2, host-3"):
        pipeline.require_counts("published", {"host-1": 5, "host-3": None, "host-2": None})


def test_present_counts_pass_through_zero_included(pipeline: ModuleType) -> None:
    assert pipeline.require_counts("ticks", {"a": 0, "b": 7}) == {"a": 0, "b": 7}


def test_the_hosts_final_published_line_is_read_and_its_absence_is_none(pipeline: ModuleType) -> None:
    log = 'INFO start\n{"published": 123, "ticks": 9}\nINFO bye\n'
    assert pipeline._final_published(log) == 123
    assert pipeline._final_published("killed before its stats line\n{not json") is None


def _full_row(**over: object) -> dict[str, object]:
    row: dict[str, object] = {
        "mode": "full", "lost": 0, "dropped": 0, "gaps": 0, "events_in_window": {},
        "websocket": {"latency_ms_p99": 40.0}, "missed_ticks": {"h1": 0, "h2": 0},
    }  # fmt: skip
    return row | over


def test_the_full_mode_target_needs_zero_missed_ticks_and_a_p99_within_100_ms(pipeline: ModuleType) -> None:
    assert pipeline.meets(_full_row())
    assert not pipeline.meets(_full_row(missed_ticks={"h1": 0, "h2": 3}))
    assert not pipeline.meets(_full_row(websocket={"latency_ms_p99": 101.0}))
    assert not pipeline.meets(_full_row(lost=1))


def test_the_calibration_is_a_positive_time_of_both_loops(calibrate: ModuleType) -> None:
    c = calibrate.calibration()
    assert c["python_1M_sqrt_loop_ms"] > 0 and c["numpy_200x_sin_100k_ms"] > 0 and c["load_average_1min"] >= 0
