"""Resilience 1: an agent host killed (SIGKILL), and one frozen 5 s (SIGSTOP, then SIGCONT), under a
running mission of the deployed fleet (tests/resilience/fleet.py: router, client-mode station, two
agent hosts, the paper's 4-UAV ring at time scale 20).

Killed: both of its UAVs are lost (the token DELETEs, held while the router link stays up), the
ring is re-planned to the two survivors, which re-converge to 180 deg gaps. Frozen: its process
and Zenoh link stay up but it publishes nothing, so its UAVs go stale (1 s) then lost (3 s) by
silence and the ring is re-planned without them; continued, they are heard again (``active``,
still the same process) and an operator re-admits the lost ones with a join (``POST
/missions/{id}/uavs``, server.formation.manager.join: placed by current bearing, assigned and
started): the mission flies all four again and re-converges to 90 deg gaps. The re-plan after the
first loss sends commands to the other frozen UAV too and waits for them (up to
``COMMAND_TIMEOUT_S`` x ``COMMAND_ATTEMPTS``), so that UAV may be heard again before the fleet
watch judges it: one or both are lost, and whichever were are re-admitted.

Figures (``RESILIENCE {json}``, wall s from the fault): ``detect_s`` (last ``uav.lost``),
``replan_s`` (the first ``mission.replanned`` after a loss), ``reconverge_s`` (the agents' own spacing
error, as a peer of the test hears it, below ``CONVERGED_DEG``); for the freeze ``detect_s`` is the
first loss, and also ``detect_last_s``, ``stale_s``, ``back_s`` (SIGCONT to both ``active``) and
``readmit_s`` (SIGCONT to all four tracking the mission again).
Bounds are generous (a loaded 2-core machine); the figures are what to read.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.integration.system.conftest import System, wait_until
from tests.integration.system.conftest import system as system  # the fixture: every process stopped at the end
from tests.resilience.fleet import HOSTS, UAVS, Watcher, deployed_fleet, event_types, spacing_error_deg

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

TIME_SCALE = 20.0
CONVERGED_DEG = 2.0
"""Spacing error (deg) below which the formation counts as re-converged for ``reconverge_s``."""
RECONVERGE_WAIT_S = 100.0
"""Wall seconds allowed to re-converge: 2000 mission s at TIME_SCALE, three times the slowest
4-UAV ring settle time (649.8 s, README). A re-admitted pair can rejoin far from its slot, and
11-15 s measured when it rejoins near it is no bound on a loaded machine (35 s failed)."""
FROZEN = HOSTS["host-b"]
FROZEN_S = 5.0
"""SIGSTOP to SIGCONT (wall s): longer than lost_after_s (3 s), shorter than Zenoh's lease (10 s)."""
SURVIVORS = HOSTS["host-a"]


def _since(t0_ns: int, event: dict[str, Any]) -> float:
    return round((event["stamp_ns"] - t0_ns) * 1e-9, 3)


def _fleet(system: System) -> dict[str, dict[str, Any]]:
    return {u["uav_id"]: u for u in system.api("GET", "/api/v1/uavs")["uavs"]}


def _replanned_to(system: System, mid: str, since_ns: int, ids: list[str]) -> dict[str, Any] | None:
    for e in event_types(system, mid, since_ns).get("mission.replanned", []):
        if sorted(e["detail"]["slot_ids"]) == sorted(ids):
            return e
    return None


def _reconverge_s(watcher: Watcher, ids: list[str], t0: float, timeout_s: float) -> float | None:
    """Wall s from ``t0`` (monotonic) until the spacing error of ``ids`` is below CONVERGED_DEG."""

    def converged() -> bool:
        err = spacing_error_deg(watcher.between(time.monotonic() - 1.0, time.monotonic()), ids)
        return err is not None and err < CONVERGED_DEG

    return time.monotonic() - t0 if wait_until(converged, timeout_s, 0.2) else None


def test_a_killed_agent_host_is_detected_replanned_around_and_the_survivors_reconverge(
    system: System, tmp_path: Path, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    with deployed_fleet(system, tmp_path, time_scale=TIME_SCALE) as fleet:
        mid, watcher = fleet.mission_id, fleet.watcher
        kill_ns = time.time_ns()
        system.kill("host-b")
        killed = time.monotonic()
        assert wait_until(lambda: _replanned_to(system, mid, kill_ns, SURVIVORS) is not None, 15), system.all_logs()
        reconverge_s = _reconverge_s(watcher, SURVIVORS, killed, RECONVERGE_WAIT_S)
        events = event_types(system, mid, kill_ns)
        lost = {e["detail"]["uav_id"]: e for e in events.get("uav.lost", [])}
        replan = _replanned_to(system, mid, kill_ns, SURVIVORS)
        assert replan is not None
        figures = {
            "fault": "agent host SIGKILL",
            "detect_s": max((_since(kill_ns, e) for e in lost.values()), default=None),
            "replan_s": _since(kill_ns, replan),
            "reconverge_s": None if reconverge_s is None else round(reconverge_s, 3),
            "lost_reasons": sorted({e["detail"]["reason"] for e in lost.values()}),
        }
        resilience_report(figures)
        assert sorted(lost) == FROZEN, lost
        assert all(_since(kill_ns, e) < 3.0 for e in lost.values()), figures  # token DELETE, held 0.5 s
        m = system.api("GET", f"/api/v1/missions/{mid}")
        assert m["state"] == "running" and sorted(u["uav_id"] for u in m["uavs"]) == SURVIVORS, m
        assert reconverge_s is not None, f"the survivors did not re-converge below {CONVERGED_DEG} deg"


def test_a_frozen_agent_host_goes_stale_then_lost_and_its_uavs_are_readmitted_when_it_continues(
    system: System, tmp_path: Path, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    with deployed_fleet(system, tmp_path, time_scale=TIME_SCALE) as fleet:
        mid, watcher = fleet.mission_id, fleet.watcher
        host = system.procs["host-b"]
        stop_ns = time.time_ns()
        host.send_signal(signal.SIGSTOP)
        stopped = time.monotonic()
        try:
            time.sleep(FROZEN_S)
        finally:
            host.send_signal(signal.SIGCONT)
        continued = time.monotonic()
        cont_ns = time.time_ns()
        assert wait_until(lambda: all(_fleet(system)[u]["link"] == "active" for u in FROZEN), 15), _fleet(system)
        back_s = time.monotonic() - continued
        assert host.poll() is None  # the same process: no restart

        def lost() -> dict[str, dict[str, Any]]:
            return {e["detail"]["uav_id"]: e for e in event_types(system, mid, stop_ns).get("uav.lost", [])}

        def settled() -> bool:  # every loss re-planned away (a re-plan may wait on commands to the frozen host)
            m = system.api("GET", f"/api/v1/missions/{mid}")
            return bool(lost()) and sorted(u["uav_id"] for u in m["uavs"]) == sorted(set(UAVS) - set(lost()))

        assert wait_until(settled, 20), (lost(), system.all_logs())
        readmitted = sorted(lost())
        for u in readmitted:  # an operator re-admits them (docs/operations.md): a join, placed by bearing
            out = system.api("POST", f"/api/v1/missions/{mid}/uavs", {"uav_id": u})
            assert any(e["type"] == "uav.joined" for e in out["events"]), out

        def flying_all() -> bool:
            f = _fleet(system)
            return all(f[u]["mode"] == "tracking" and f[u]["missions"] == [mid] for u in UAVS)

        assert wait_until(flying_all, 15), _fleet(system)
        readmit_s = time.monotonic() - continued
        reconverge_s = _reconverge_s(watcher, UAVS, continued, RECONVERGE_WAIT_S)
        events = event_types(system, mid, stop_ns)
        stale = {e["detail"]["uav_id"]: e for e in events.get("uav.stale", []) if e["stamp_ns"] < cont_ns}
        losses = lost()
        joined = {e["detail"]["uav_id"]: e for e in events.get("uav.joined", [])}
        replans = [e for e in events.get("mission.replanned", []) if e["detail"]["reason"].endswith(" lost")]
        figures = {
            "fault": f"agent host SIGSTOP {FROZEN_S:g} s, SIGCONT",
            "frozen_s": round(continued - stopped, 3),
            "stale_s": max((_since(stop_ns, e) for e in stale.values()), default=None),
            "detect_s": min((_since(stop_ns, e) for e in losses.values()), default=None),
            "detect_last_s": max((_since(stop_ns, e) for e in losses.values()), default=None),
            "replan_s": min((_since(stop_ns, e) for e in replans), default=None),
            "lost": sorted(losses),
            "back_s": round(back_s, 3),
            "readmit_s": round(readmit_s, 3),
            "reconverge_s": None if reconverge_s is None else round(reconverge_s, 3),
        }
        resilience_report(figures)
        assert sorted(stale) == FROZEN, stale  # both silent for 1 s
        assert set(losses) <= set(FROZEN) and replans, (losses, replans)
        assert all(e["detail"]["reason"].startswith("no state for") for e in losses.values()), losses  # silence
        assert 2.5 <= min(_since(stop_ns, e) for e in losses.values()) < 4.5, figures  # lost after 3 s
        assert sorted(joined) == readmitted, joined
        m = system.api("GET", f"/api/v1/missions/{mid}")
        assert m["state"] == "running" and sorted(u["uav_id"] for u in m["uavs"]) == UAVS, m
        assert reconverge_s is not None, f"the re-admitted ring did not re-converge below {CONVERGED_DEG} deg"
