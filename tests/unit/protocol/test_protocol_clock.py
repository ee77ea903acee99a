"""Mission clock (protocol.clock, DESIGN §7)."""

from __future__ import annotations

import time

import pytest

from protocol.clock import TIME_SCALE_MAX, check_time_scale, mission_time_s, now_ns


def test_mission_time_formula() -> None:
    t0 = 1_765_000_000_000_000_000
    assert mission_time_s(t0 + 2_500_000_000, t0_ns=t0, time_scale=1.0) == pytest.approx(2.5, abs=1e-12)
    assert mission_time_s(t0 + 2_500_000_000, t0_ns=t0, time_scale=10.0) == pytest.approx(25.0, abs=1e-12)
    assert mission_time_s(t0 - 1_000_000_000, t0_ns=t0, time_scale=2.0) == pytest.approx(-2.0, abs=1e-12)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan")])
def test_mission_time_rejects_bad_scale(scale: float) -> None:
    with pytest.raises(ValueError, match="time_scale must be > 0"):
        mission_time_s(0, t0_ns=0, time_scale=scale)


def test_now_ns_is_unix_epoch_nanoseconds() -> None:
    before = time.time_ns()
    stamp = now_ns()
    assert isinstance(stamp, int)
    assert before <= stamp <= time.time_ns()


@pytest.mark.parametrize("scale", [0.0, -1.0, 1000.5, float("nan"), float("inf")])
def test_check_time_scale_refuses_outside_its_range_by_the_callers_name(scale: float) -> None:
    with pytest.raises(ValueError, match=r"^time_scale must be in \(0, 1000\], got "):
        check_time_scale(scale)
    with pytest.raises(ValueError, match=r"^--time-scale must be in \(0, 1000\], got "):
        check_time_scale(scale, name="--time-scale")


def test_check_time_scale_returns_an_accepted_scale() -> None:
    assert [check_time_scale(s) for s in (1e-6, 1.0, TIME_SCALE_MAX)] == [1e-6, 1.0, 1000.0]
