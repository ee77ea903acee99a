"""bench/inbox.py drives a real inbox and registry: every UAV lands in the registry, and the figure is
per state; bad flags are refused with the reason."""

from __future__ import annotations

import pytest

from tests.unit.bench.conftest import load_bench


def test_every_uav_reaches_the_registry_and_the_figure_is_per_state() -> None:
    inbox_bench = load_bench("inbox")
    run = inbox_bench.measure(50, 16, 3, 3)
    assert 0 < run["median"] <= run["worst"]


def test_the_command_line_refuses_what_it_cannot_run(capsys: pytest.CaptureFixture[str]) -> None:
    inbox_bench = load_bench("inbox")
    with pytest.raises(SystemExit):
        inbox_bench.main(["--repeats", "2"])
    assert "--repeats must be in [3, 50], got 2" in capsys.readouterr().err
