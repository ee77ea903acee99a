"""bench/hub.py drives a real Hub: every client is sent every round's frame, of the mission's UAVs,
and the figures it prints are per round and per state."""

from __future__ import annotations

import asyncio
import json

import pytest

from server.hub import messages as wm
from tests.unit.bench.conftest import load_bench


def test_every_client_gets_every_round_and_the_frame_is_the_hub_s() -> None:
    hub_bench = load_bench("hub")
    run = asyncio.run(hub_bench.measure(3, 40, 5, 3, 16))
    assert run["clients"] == 3
    frame = wm.encode(wm.state_frame(hub_bench.MISSION, sorted(hub_bench.rounds_of(40, 2)[1], key=lambda s: s.uav_id)))
    # the seq and stamp of a round change the text by a few bytes at most
    assert abs(run["frame_bytes"] - len(frame)) < 40 * 30
    assert json.loads(frame)["op"] == "state" and len(json.loads(frame)["samples"]) == 40
    assert 0 < run["cpu_ms_per_round"]["median"] <= run["cpu_ms_per_round"]["worst"]


def test_the_command_line_refuses_what_it_cannot_run(capsys: pytest.CaptureFixture[str]) -> None:
    hub_bench = load_bench("hub")
    with pytest.raises(SystemExit):
        hub_bench.main(["--uavs", "5"])
    assert "--uavs must be in [10, 20000], got 5" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        hub_bench.main(["--clients", "1,x"])
    assert "--clients must be comma-separated integers" in capsys.readouterr().err
