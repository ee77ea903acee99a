"""The plausibility gate across the station/worker boundary (server.ingest.gate_link, issue 15): the
limits line round-trips and refuses what is not one, with the reason; quarantine notes parse, skip
junk and merge; the station's WorkerGate tells the worker only when the limits change, and adds what it
judged itself (the direct feed) to the worker's notes and counts."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import pytest

from protocol import UavState
from protocol.mission import MissionSpec
from protocol.plausible import KINDS, ImplausibleKind, PlausibilityLimits, limits_for
from server.ingest.gate_link import WorkerGate, limits_line, merge_notes, parse_limits_line, parse_notes
from server.ingest.states import StateGate, mission_limits

LIM = limits_for(airspeed_max_mps=30.0, turn_rate_max_radps=0.3, wind_mps=(3.0, 4.0), time_scale=5.0)


def test_the_limits_line_round_trips() -> None:
    line = limits_line({"m1": LIM, "m2": PlausibilityLimits(speed_max_mps=25.0, turn_rate_max_radps=0.2)})
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    got = parse_limits_line(line)
    assert got["m1"] == LIM and got["m1"].speed_max_mps == 35.0 and got["m1"].time_scale == 5.0
    assert got["m2"].time_scale is None and got["m2"].bounds == PlausibilityLimits(25.0, 0.2).bounds
    assert parse_limits_line(limits_line({})) == {}


@pytest.mark.parametrize(
    ("raw", "why"),
    [
        (b"{not json", "not JSON"),
        (b"[1, 2]", "expected"),
        (b'{"limits": {}, "more": 1}', "expected"),
        (b'{"limits": {"m1": {"speed_max_mps": 30}}}', "expected exactly"),
        (b'{"limits": {"m1": {"speed_max_mps": true, "turn_rate_max_radps": 0.3, "time_scale": null}}}', "finite"),
        (b'{"limits": {"m1": {"speed_max_mps": "30", "turn_rate_max_radps": 0.3, "time_scale": null}}}', "finite"),
        (b'{"limits": {"m1": {"speed_max_mps": 1e400, "turn_rate_max_radps": 0.3, "time_scale": null}}}', "finite"),
        (b'{"limits": {"m1": {"speed_max_mps": -1, "turn_rate_max_radps": 0.3, "time_scale": null}}}', "> 0"),
        (b'{"limits": {"m1": {"speed_max_mps": 30, "turn_rate_max_radps": 0.3, "time_scale": 0}}}', "time_scale"),
    ],
)
def test_a_bad_limits_line_is_refused_with_its_reason(raw: bytes, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        parse_limits_line(raw)


def test_limits_with_nan_are_never_written() -> None:
    with pytest.raises(ValueError):
        PlausibilityLimits(speed_max_mps=math.nan, turn_rate_max_radps=0.3)  # refused before any line


def test_notes_parse_skip_junk_and_merge() -> None:
    notes = parse_notes({"uav-1": [3, "speed"], "uav-2": [0, "turn"], "uav-3": [True, "turn"], "uav-4": [1, "nope"],
                         "uav-5": "x", "uav-6": [2, "time_jump"]})  # fmt: skip
    assert notes == {"uav-1": (3, "speed"), "uav-6": (2, "time_jump")}
    assert parse_notes(None) == {} and parse_notes([1]) == {}
    merge_notes(notes, {"uav-1": (2, "turn"), "uav-7": (1, "seq_back")})
    assert notes == {"uav-1": (5, "turn"), "uav-6": (2, "time_jump"), "uav-7": (1, "seq_back")}


class Worker:
    """What WorkerGate talks to: the limits it was sent, notes and counters as a report gave them."""

    def __init__(self) -> None:
        self.sent: list[dict[str, PlausibilityLimits]] = []
        self.notes: dict[str, tuple[int, ImplausibleKind]] = {}
        self.c: dict[str, float] = {f"quarantined_{k}": 0.0 for k in KINDS} | {"plausible_restarts": 0.0}

    def set_limits(self, by_mission: Mapping[str, PlausibilityLimits]) -> None:
        self.sent.append(dict(by_mission))

    def take_quarantined(self) -> dict[str, tuple[int, ImplausibleKind]]:
        notes, self.notes = self.notes, {}
        return notes

    def counters(self) -> dict[str, float]:
        return dict(self.c)


def _spec(airspeed_max: float) -> MissionSpec:
    return MissionSpec.model_validate(
        {"uavs": [{"id": "uav-1", "position_m": [500, 0]}], "airspeed_max_mps": airspeed_max}
    )


def test_the_worker_is_told_the_limits_only_when_they_change() -> None:
    w = Worker()
    gate = WorkerGate(w)
    a, b = _spec(30.0), _spec(25.0)
    gate.follow([("m1", a, 1.0)])
    gate.follow([("m1", a, 1.0)])  # the same spec object and scale: nothing new
    gate.follow([("m1", a, 2.0), ("m2", b, 1.0)])
    gate.follow([("m2", b, 1.0)])
    gate.follow([])
    assert w.sent == [
        {"m1": mission_limits(a, 1.0)},
        {"m1": mission_limits(a, 2.0), "m2": mission_limits(b, 1.0)},
        {"m2": mission_limits(b, 1.0)},
        {},
    ]
    states: list[UavState] = []
    assert gate.admit(states) is states


def test_what_the_station_judged_itself_is_added_to_the_workers_notes_and_counts(
    make_state: Callable[..., UavState],
) -> None:
    w = Worker()
    local = StateGate(clock=lambda: 0.0)
    gate = WorkerGate(w, local)
    w.notes = {"uav-1": (2, "speed")}
    w.c["quarantined_speed"], w.c["plausible_restarts"] = 7.0, 1.0
    first = make_state("uav-2", 300.0, 0.0, seq=1, t_s=1.0, stamp_ns=1_700_000_000_000_000_000)
    jump = make_state("uav-2", 9000.0, 0.0, seq=2, t_s=1.1, stamp_ns=1_700_000_000_100_000_000)
    assert local.admit([first, jump]) == [first]
    assert gate.take_quarantined() == {"uav-1": (2, "speed"), "uav-2": (1, "speed")}
    assert gate.take_quarantined() == {}
    assert gate.counts() == {"speed": 8, "turn": 0, "seq_back": 0, "time_jump": 0, "restarts": 1}
