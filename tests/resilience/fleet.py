"""A deployed fleet as real processes for the fault tests (DESIGN §1 "Deployed", §4):
``skyring router`` on a free loopback port, ``skyring serve`` in client mode to it (temporary
SQLite), ``skyring target`` and two ``skyring agent`` hosts (peers connected to the router), and
a Zenoh peer of the test (:class:`Watcher`) that records every UAV state and reads the agent
hosts' stats queryable (``{prefix}/agent/{host}/stats``, uav_agent/host.py) over the peers'
direct links, so it keeps seeing the fleet while the router is down.

:func:`deployed_fleet` starts it all and the paper's 4-UAV ring through the API, on the system
tests' :class:`~tests.integration.system.conftest.System` (its ``system`` fixture stops every
process afterwards). Its ``placements`` put agent hosts elsewhere (a
:class:`~tests.integration.system.conftest.Placement` each: the router endpoint, a command prefix
such as ``ip netns exec NAME``, extra arguments): tests/resilience/test_network_faults.py runs them
in network namespaces of their own, the router also listening on the namespaces' links.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from protocol import DecodeError, UavState, decode
from protocol.presets import load_preset
from protocol.zenoh_config import build_config
from tests.integration.system.conftest import Placement, System, wait_until

UAVS = ["uav-1", "uav-2", "uav-3", "uav-4"]
HOSTS = {"host-a": ["uav-1", "uav-2"], "host-b": ["uav-3", "uav-4"]}
"""Each ring neighbour pair (1-2, 2-3, 3-4, 4-1 in slot order ccw) spans both hosts at least twice."""


def start_router(system: System, timeout_s: float = 30.0, *, also_listen: Sequence[str] = ()) -> float:
    """(Re)start ``skyring router`` on ``system.zenoh_port`` (and ``also_listen``: the root side of
    agent-host namespaces' links); wall seconds until it accepts TCP on loopback."""
    t0 = time.monotonic()
    system.spawn("router", ["router", "--listen", system.router, *(a for e in also_listen for a in ("--listen", e))])

    def accepting() -> bool:
        with socket.socket() as s:
            s.settimeout(0.5)
            return s.connect_ex(("127.0.0.1", system.zenoh_port)) == 0

    assert wait_until(accepting, timeout_s, 0.05), system.log("router")
    return time.monotonic() - t0


EVERY_STATE = "skyring/uav/*/state"
FLEET_STATES = "skyring/uav/uav-$*/state"
"""The states of :data:`UAVS` only (``$*``: any part of a chunk), not those of a test's load."""


class Watcher:
    """A Zenoh peer of the test: every UAV state on ``states_key`` with its receipt time (monotonic s;
    and wall UNIX ns in :attr:`received_ns`, same index, to compare with the sender's ``stamp_ns``),
    and host stats; payloads on a state key that do not decode, or whose ``uav_id`` is not the key's,
    are counted in :attr:`refused`."""

    def __init__(self, router: str, states_key: str = EVERY_STATE) -> None:
        self.lock = threading.Lock()
        self.states: list[tuple[float, UavState]] = []
        self.received_ns: list[int] = []
        self.refused = 0
        """Payloads on a state key that are no valid UavState."""
        self.session = zenoh.open(build_config(mode="peer", connect=[router]))
        self.sub = self.session.declare_subscriber(states_key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            st = decode(sample.payload.to_bytes(), UavState)
            if str(sample.key_expr) != f"skyring/uav/{st.uav_id}/state":
                raise DecodeError(f"uav_id {st.uav_id!r} does not match its key")
        except DecodeError:  # a fuzz test's payload on a UAV's key (test_payload_fuzz.py)
            with self.lock:
                self.refused += 1
            return
        with self.lock:
            self.states.append((time.monotonic(), st))
            self.received_ns.append(time.time_ns())

    def between(self, t0: float, t1: float) -> list[UavState]:
        """States received between the monotonic times ``t0`` and ``t1``."""
        with self.lock:
            return [st for t, st in self.states if t0 <= t <= t1]

    def latencies_s(self, t0: float, t1: float, ids: Sequence[str]) -> list[float]:
        """Receipt wall time minus ``stamp_ns`` (s) of the states of ``ids`` received between the
        monotonic times ``t0`` and ``t1`` (one machine, one clock)."""
        with self.lock:
            return [
                (r - st.stamp_ns) * 1e-9
                for (t, st), r in zip(self.states, self.received_ns, strict=True)
                if t0 <= t <= t1 and st.uav_id in ids
            ]

    def host_stats(self, host: str) -> dict[str, Any]:
        """The stats queryable's reply of agent host ``host`` (a few tries)."""
        for _ in range(5):
            for r in self.session.get(f"skyring/agent/{host}/stats", timeout=5.0):
                if r.ok is not None:
                    out: dict[str, Any] = json.loads(r.ok.payload.to_bytes())
                    return out
            time.sleep(0.2)
        raise AssertionError(f"no stats from {host}")

    def neighbour_samples(self) -> dict[str, int]:
        """Per UAV, how many neighbour states its agent has taken in so far (target excluded)."""
        out: dict[str, int] = {}
        for host in HOSTS:
            for uid, v in self.host_stats(host)["vehicles"].items():
                out[uid] = sum(n for key, n in v["received"].items() if "/uav/" in key)
        return out

    def close(self) -> None:
        self.sub.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]


@dataclass
class Deployed:
    """A running mission of a deployed fleet."""

    mission_id: str
    watcher: Watcher


def client_env(system: System, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of ``skyring serve`` as a client of ``system``'s router, plus ``extra``."""
    return {"SKYRING_ZENOH_CONNECT": json.dumps([system.router]), **(extra or {})}


@contextmanager
def deployed_fleet(
    system: System,
    tmp_path: Path,
    *,
    time_scale: float,
    serve_env: Mapping[str, str] | None = None,
    watch: str = EVERY_STATE,
    placements: Mapping[str, Placement] | None = None,
) -> Iterator[Deployed]:
    """Router, client-mode server (:func:`client_env` with ``serve_env``), target, two agent hosts,
    the paper's 4-UAV ring started at ``time_scale``; enters once the station reports every UAV
    ``tracking`` the mission and 2 s later (every agent hears its neighbours); the watcher (of the
    states on ``watch``) is closed on leaving. ``placements``: per host, where it runs (default: on
    loopback, like everything else); the router also listens on their endpoints."""
    placed = placements or {}
    start_router(system, also_listen=sorted({p.connect for p in placed.values() if p.connect is not None}))
    system.serve(client_env(system, serve_env))
    spec_path = tmp_path / "paper-4uav-ring.json"
    spec_path.write_text(load_preset("paper-4uav-ring").model_dump_json())
    system.target()
    system.agents(spec_path, HOSTS, placed)
    watcher = Watcher(system.router, watch)
    try:
        yield _started(system, spec_path, watcher, time_scale)
    finally:
        watcher.close()


def _started(system: System, spec_path: Path, watcher: Watcher, time_scale: float) -> Deployed:
    def fleet() -> dict[str, dict[str, Any]]:
        return {u["uav_id"]: u for u in system.api("GET", "/api/v1/uavs")["uavs"]}

    assert wait_until(lambda: all(fleet().get(u, {}).get("link") == "active" for u in UAVS), 60), system.all_logs()
    mission_id: str = system.api("POST", "/api/v1/missions", json.loads(spec_path.read_text()))["id"]
    system.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": time_scale})

    def tracking() -> bool:
        f = fleet()
        return all(f[u]["mode"] == "tracking" and f[u]["mission_id"] == mission_id for u in UAVS)

    assert wait_until(tracking, 30), system.all_logs()
    time.sleep(2.0)
    return Deployed(mission_id, watcher)


def event_types(system: System, mission_id: str, since_ns: int = 0) -> dict[str, list[dict[str, Any]]]:
    """The mission's events stamped at or after ``since_ns``, by type."""
    out: dict[str, list[dict[str, Any]]] = {}
    for e in system.events(mission_id):
        if e["stamp_ns"] >= since_ns:
            out.setdefault(e["type"], []).append(e)
    return out


def spacing_error_deg(states: list[UavState], ids: list[str]) -> float | None:
    """Max |gap - 360/n| (deg) over the CCW gaps between the newest states of ``ids`` in slot order
    (bearings and slots as the agents report them); None while one of them has no such state."""
    newest = {st.uav_id: st for st in states if st.uav_id in ids and st.slot is not None and st.bearing_rad is not None}
    if set(newest) != set(ids):
        return None
    by_slot = sorted(newest.values(), key=lambda st: st.slot or 0)
    b = [st.bearing_rad or 0.0 for st in by_slot]
    n = len(b)
    gaps = [math.degrees((b[(i + 1) % n] - b[i]) % (2 * math.pi)) for i in range(n)]
    return max(abs(g - 360.0 / n) for g in gaps)
