"""Resilience 5: network faults between an agent-host namespace and the router (issue 13).

Deployed as in tests/resilience/fleet.py, but each agent host runs in a network namespace of its
own (tests/resilience/netns.py), linked to the root namespace by a veth pair, and connects to
``skyring router`` on the link's root-side address; the station (client mode), the target and
the test's Zenoh peer (the :class:`~tests.resilience.fleet.Watcher`) stay on loopback. A host's
only link is the one to the router (checked), so every state it sends and every neighbour state
it reads crosses the interface and the fault. The hosts run as Zenoh *clients*: a Zenoh 1.10
router relays nothing between two peers that cannot link to each other (peer-to-peer routing
assumes a full mesh; ``peers_failover_brokering`` is gone), so a peer that reaches only the
router would hear neither the target nor the other host (measured: zero samples either way).
host-b's namespace is left alone: its UAVs are the control group. The paper's 4-UAV ring flies
at ``TIME_SCALE``.

1. **Loss and delay** on host-a's link for ``DEGRADED_S``: ``LOSS_PERCENT`` % of TCP packets
   dropped each way (nft ``numgen random``) and ``DELAY_S`` added each way (``tc netem`` where the
   kernel has it, else the TUN relay of tests/resilience/delayline.py). Self-checks first: a TCP
   round trip gains ``2 * DELAY_S``; afterwards the nft counters show the drop ratio. The design's
   promise (DESIGN §4, the registry's thresholds of 1 s stale / 3 s lost): TCP retransmits what
   the link loses long before a UAV could be judged lost, so no ``uav.lost``, no re-plan, no abort,
   every state arrives (no seq gap; states are published with congestion control BLOCK) and the
   latency grows by about the one-way delay.
2. **Partition** for ``PARTITION_S``: every packet between host-a and the router dropped. Nothing
   of host-a is heard (no other path); its UAVs go stale after 1 s and lost after 3 s of silence
   (counted from the last state heard, like the frozen-host test), the ring is re-planned to
   host-b's pair, whose UAVs never go stale: host-b's states never stall 1 s or more. A router
   blocks up to its ``wait_before_close`` on each BLOCK state it cannot queue for the partitioned
   client and meanwhile forwards nothing else from that state's sender (eclipse-zenoh/zenoh#1876):
   with Zenoh's 5 s, host-b's states reached the station 5 s late, its UAVs were lost and the
   mission aborted (issue 13). A Skyring router waits 0.5 s (``protocol.zenoh_config``), then
   closes the stuck link; a second sender's BLOCK state of the same priority already on its way to
   the cut host waits behind the first as long again (two waits in a row: host-b's states stopped
   1.0-1.1 s), so target states go at a priority of their own.
3. **Heal**: host-a's UAVs are heard again (``active``: its Zenoh session re-links, or re-opens
   when Zenoh's lease of 10 s ran out during the partition) and an operator re-admits the lost
   ones with a join (docs/operations.md; retried while the station refuses it as stale, which a
   loaded machine's late state can make it do once), so the mission flies all four again.

Figures (``RESILIENCE {json}``): per phase (``baseline``, ``degraded``, ``partition``, ``healed``)
and UAV, states received / expected (by seq and by the publish rate), seq gaps and latency
p50/p99 (the watcher's receipt wall time minus the state's ``stamp_ns``: one machine, one
clock); stale/lost events per phase; ``stale_s`` / ``lost_s`` after the last state heard;
``resume_s`` (heal to all four active with a fresh state), ``readmit_s`` (heal to all four
tracking the mission); the round trips of the self-check, the drop counters, the delay line's own
figures. Durations are the issue's (30 s, 15 s); the file takes 75-130 s wall (2 cores, load 7-13).
"""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from protocol.zenoh_config import ROUTER_WAIT_BEFORE_CLOSE_US
from server.settings import Settings
from tests.integration.system.conftest import ADMIN_TOKEN, Placement, System, wait_until
from tests.integration.system.conftest import system as system  # the fixture: every process stopped at the end
from tests.resilience.delayline import delay_line
from tests.resilience.fleet import HOSTS, UAVS, Watcher, deployed_fleet, event_types
from tests.resilience.netns import NetHost, net_hosts, tcp_rtts_s

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

TIME_SCALE = 1.0
"""Mission time at wall speed: each UAV publishes 10 states/s, the rate a real telemetry link
carries; the registry's thresholds are wall seconds, so a faster mission would only add load."""
STATE_HZ = 10.0 * TIME_SCALE
LOSS_PERCENT = 5
DELAY_S = 0.05
DEGRADED_S = 30.0
PARTITION_S = 15.0
FAULTED = HOSTS["host-a"]
CONTROL = HOSTS["host-b"]
ROUTER_BLOCK_S = ROUTER_WAIT_BEFORE_CLOSE_US * 1e-6
"""A Skyring router's ``transport/link/tx/queue/congestion_control/block/wait_before_close`` (0.5 s;
Zenoh 1.10's default is 5 s): how long it blocks on a BLOCK message for a link whose queue is full
before closing that link, forwarding nothing else of the sender meanwhile."""
STALE_S = Settings.model_fields["stale_after_s"].default
"""The registry's stale threshold (1 s): host-b's states must never stop that long."""
JOIN_RETRY_S = 20.0
"""How long a re-admission is retried while the station refuses it as stale (:func:`_join`)."""
RESUME_WAIT_S = 45.0
"""Heal to every UAV active again: a TCP connect attempt made during the partition is retried
with back-off (SYN at 1, 3, 7, 15 s), so a session re-opens seconds after the heal."""


def _percentile_ms(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return round(1000 * ordered[min(len(ordered) - 1, int(q * len(ordered)))], 1)


def _window(watcher: Watcher, t0: float, t1: float) -> dict[str, dict[str, Any]]:
    """Per UAV, what the watcher heard between the monotonic times ``t0`` and ``t1``."""
    states = watcher.between(t0, t1)
    with watcher.lock:
        timed = [(t, st) for t, st in watcher.states if t0 <= t <= t1]
    out: dict[str, dict[str, Any]] = {}
    for u in UAVS:
        seqs = sorted({st.seq for st in states if st.uav_id == u})
        heard = sorted(t for t, st in timed if st.uav_id == u)
        by_seq = seqs[-1] - seqs[0] + 1 if seqs else 0
        lat = watcher.latencies_s(t0, t1, [u])
        out[u] = {
            "received": len(seqs),
            "expected_by_seq": by_seq,
            "expected_by_rate": round(STATE_HZ * (t1 - t0)),
            "seq_gaps": sum(1 for a, b in itertools.pairwise(seqs) if b > a + 1),
            "missing": by_seq - len(seqs),
            "max_gap_s": round(max((b - a for a, b in itertools.pairwise(heard)), default=0.0), 3),
            "latency_ms_p50": _percentile_ms(lat, 0.5),
            "latency_ms_p99": _percentile_ms(lat, 0.99),
        }
    return out


def _gaps_over(watcher: Watcher, t0: float, t1: float, ids: list[str], over_s: float) -> list[list[float]]:
    """Every receipt gap longer than ``over_s`` of the UAVs ``ids`` between the monotonic times ``t0``
    and ``t1``, as ``[s after t0 the gap began, gap s]``: two router waits in a row show as two gaps
    with one state between them, which ``max_gap_s`` alone would report as one wait."""
    with watcher.lock:
        heard = {u: sorted(t for t, st in watcher.states if t0 <= t <= t1 and st.uav_id == u) for u in ids}
    gaps = {
        (round(a - t0, 2), round(b - a, 3))
        for ts in heard.values()
        for a, b in itertools.pairwise(ts)
        if b - a > over_s
    }
    return [list(g) for g in sorted(gaps)]


def _link_events(system: System, mid: str, t0_ns: int, t1_ns: int) -> dict[str, list[str]]:
    """UAV ids of the stale/lost/active events stamped in [t0_ns, t1_ns), by type."""
    out: dict[str, list[str]] = {}
    for kind, events in event_types(system, mid, t0_ns).items():
        if kind in ("uav.stale", "uav.lost", "uav.active"):
            out[kind] = [e["detail"]["uav_id"] for e in events if e["stamp_ns"] < t1_ns]
    return out


def _fleet(system: System) -> dict[str, dict[str, Any]]:
    return {u["uav_id"]: u for u in system.api("GET", "/api/v1/uavs")["uavs"]}


def _self_check_delay(host: NetHost, before_s: list[float], after_s: list[float]) -> dict[str, Any]:
    gain_s = statistics.median(after_s) - statistics.median(before_s)
    out = {
        "rtt_ms_veth": round(1000 * statistics.median(before_s), 2),
        "rtt_ms_delayed": round(1000 * statistics.median(after_s), 2),
        "rtt_ms_delayed_min": round(1000 * min(after_s), 2),
    }
    # every packet is held DELAY_S each way: no round trip can be shorter than 2 * DELAY_S
    assert min(after_s) >= 2 * DELAY_S * 0.98, (host.name, out)
    assert gain_s <= 2 * DELAY_S + 0.1, (host.name, out)  # and a loaded machine adds little to it
    return out


def _heal_and_readmit(system: System, mid: str, part0_ns: int, heal_ns: int) -> dict[str, Any]:
    """After the heal: wall s until all four are active with a fresh state (``resume_s``), then,
    the faulted host's losses during the partition (``lost``) re-planned away, until the re-admitted
    ones fly the mission again (``readmit_s``); None for what did not happen in time."""
    healed = time.monotonic()

    def resumed() -> bool:
        f = _fleet(system)
        return all(f[u]["link"] == "active" and f[u]["last_seen_ns"] > heal_ns for u in UAVS)

    out: dict[str, Any] = {"resume_s": None, "readmit_s": None, "lost": [], "joined": []}
    if not wait_until(resumed, RESUME_WAIT_S, 0.05):
        return out
    out["resume_s"] = round(time.monotonic() - healed, 3)
    lost = sorted(set(_link_events(system, mid, part0_ns, heal_ns).get("uav.lost", [])) & set(FAULTED))
    out["lost"] = lost

    def mission() -> dict[str, Any]:
        m: dict[str, Any] = system.api("GET", f"/api/v1/missions/{mid}")
        return m

    def settled() -> bool:  # every loss re-planned away (or the mission over) before re-admitting
        m = mission()
        return m["state"] != "running" or sorted(u["uav_id"] for u in m["uavs"]) == sorted(set(UAVS) - set(lost))

    if not wait_until(settled, 20) or mission()["state"] != "running":
        return out
    out["joins_refused_stale"] = 0
    for u in lost:  # an operator re-admits them (docs/operations.md): a join, placed by bearing
        done = _join(system, mid, u, out)
        out["joined"] += [e["detail"]["uav_id"] for e in done["events"] if e["type"] == "uav.joined"]

    def flying_all() -> bool:
        f = _fleet(system)
        return all(f[u]["mode"] == "tracking" and f[u]["missions"] == [mid] for u in UAVS)

    if wait_until(flying_all, 20):
        out["readmit_s"] = round(time.monotonic() - healed, 3)
    return out


def _join(system: System, mid: str, uav_id: str, out: dict[str, Any]) -> dict[str, Any]:
    """Join ``uav_id`` to the mission as an operator would: again, for up to ``JOIN_RETRY_S``, while the
    station refuses it as stale (on a loaded machine a healed UAV's state may come 1 s late once more);
    each refusal counted in ``out["joins_refused_stale"]``. Any other refusal fails at once."""
    deadline = time.monotonic() + JOIN_RETRY_S
    while True:
        r = httpx.post(
            f"{system.base}/api/v1/missions/{mid}/uavs",
            json={"uav_id": uav_id},
            headers={"Authorization": f"Bearer {ADMIN_TOKEN}"},
            timeout=30.0,
        )
        stale = (
            r.status_code == 409 and r.json().get("code") == "join_refused" and "stale" in r.json().get("detail", "")
        )
        if not stale or time.monotonic() > deadline:
            assert r.status_code < 400, f"join {uav_id}: {r.status_code} {r.text}"
            done: dict[str, Any] = r.json()
            return done
        out["joins_refused_stale"] += 1
        time.sleep(0.5)


def _silence_s(system: System, mid: str, watcher: Watcher, part0_ns: int, heal_ns: int) -> dict[str, dict[str, float]]:
    """Per faulted UAV, its ``uav.stale`` / ``uav.lost`` during the partition, in s after the last
    of its states the watcher heard (what the registry judges by: the age of the last state)."""
    with watcher.lock:
        heard = [(st.uav_id, r) for (_, st), r in zip(watcher.states, watcher.received_ns, strict=True)]
    last = {u: max((r for uid, r in heard if uid == u and r < heal_ns), default=part0_ns) for u in FAULTED}
    out: dict[str, dict[str, float]] = {"stale_s": {}, "lost_s": {}}
    for kind, key in (("uav.stale", "stale_s"), ("uav.lost", "lost_s")):
        for e in event_types(system, mid, part0_ns).get(kind, []):
            u = e["detail"]["uav_id"]
            if e["stamp_ns"] < heal_ns and u in FAULTED and u not in out[key]:
                out[key][u] = round((e["stamp_ns"] - last[u]) * 1e-9, 3)
    return out


def test_loss_delay_then_a_partition_between_an_agent_namespace_and_the_router(
    system: System, tmp_path: Path, resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    with net_hosts("a", "b") as ns:
        faulted = ns["a"]
        placements = {  # clients: a Zenoh 1.10 router relays nothing between peers that cannot link
            host: Placement(ns[tag].endpoint(system.zenoh_port), tuple(ns[tag].wrap), ("--mode", "client"))
            for host, tag in (("host-a", "a"), ("host-b", "b"))
        }
        with deployed_fleet(system, tmp_path, time_scale=TIME_SCALE, placements=placements) as fleet:
            mid, watcher = fleet.mission_id, fleet.watcher
            base0 = time.monotonic()
            links = {tag: h.links() for tag, h in ns.items()}

            # 1. loss and delay (self-checked)
            veth_rtts = tcp_rtts_s(faulted, 10)
            delay = delay_line(faulted, DELAY_S)
            delay.start()
            try:
                checks = _self_check_delay(faulted, veth_rtts, tcp_rtts_s(faulted, 10))
                faulted.lose(LOSS_PERCENT)
                deg0, deg0_ns = time.monotonic(), time.time_ns()
                time.sleep(DEGRADED_S)
                deg1, deg1_ns = time.monotonic(), time.time_ns()
                fleet_degraded = _fleet(system)
                counters = faulted.fault_counters()
                # 2. partition (replacing the loss rule at once), the delay line removed under it
                faulted.partition()
                part0, part0_ns = time.monotonic(), time.time_ns()
            finally:
                delay.stop()
            time.sleep(max(0.0, PARTITION_S - (time.monotonic() - part0)))
            part_counters = faulted.fault_counters()

            # 3. heal, and re-admit what was lost
            faulted.heal()
            heal, heal_ns = time.monotonic(), time.time_ns()
            after = _heal_and_readmit(system, mid, part0_ns, heal_ns)
            time.sleep(3.0)  # a late loss would show by now
            end, end_ns = time.monotonic(), time.time_ns()

            events = event_types(system, mid, deg0_ns)
            m = system.api("GET", f"/api/v1/missions/{mid}")
            phases = {
                "baseline": _window(watcher, base0, deg0),
                "degraded": _window(watcher, deg0, deg1),
                "partition": _window(watcher, part0 + 0.5, heal),
                "healed": _window(watcher, heal + (after["resume_s"] or 0.0), end),
                "after_partition": _window(watcher, part0, end),
            }
            figures = {
                "fault": f"host-a netns: {LOSS_PERCENT} % loss + {DELAY_S * 1000:g} ms delay {DEGRADED_S:g} s, "
                f"partition {PARTITION_S:g} s, heal",
                "time_scale": TIME_SCALE,
                "links": {tag: sorted({f"{a}:{p}" for a, p in ls}) for tag, ls in links.items()},
                "self_check": {**checks, "delay_line": delay.figures()},
                "loss_counters": {**counters, "ratio": round(counters["dropped"] / max(1, counters["seen"]), 4)},
                "partition_counters": part_counters,
                "phases": phases,
                "control_max_gap_s_from_partition": max(phases["after_partition"][u]["max_gap_s"] for u in CONTROL),
                "control_gaps_over_0_2_s": _gaps_over(watcher, part0, end, CONTROL, 0.2),
                "events_degraded": _link_events(system, mid, deg0_ns, deg1_ns),
                "events_partition": _link_events(system, mid, part0_ns, heal_ns),
                "events_after_heal": _link_events(system, mid, heal_ns, end_ns),
                "replans_degraded": sum(1 for e in events.get("mission.replanned", []) if e["stamp_ns"] < part0_ns),
                **_silence_s(system, mid, watcher, part0_ns, heal_ns),
                **after,
                "mission_state": m["state"],
                "mission_uavs": sorted(u["uav_id"] for u in m["uavs"]),
            }
            resilience_report(figures)

        # each namespace's only link: to the router, over its veth
        for tag, ls in links.items():
            assert ls and all(a == ns[tag].root_ip and p == system.zenoh_port for a, p in ls), (tag, ls)
        # 1. loss + delay: the rule dropped what it says, and the fleet flew through it untouched
        assert counters["seen"] >= 100 and 0.02 <= figures["loss_counters"]["ratio"] <= 0.09, counters
        assert not figures["events_degraded"].get("uav.lost") and figures["replans_degraded"] == 0, figures
        assert all(fleet_degraded[u]["mode"] == "tracking" and fleet_degraded[u]["link"] == "active" for u in UAVS)
        for u in UAVS:
            w = phases["degraded"][u]
            assert w["missing"] == 0 and w["received"] >= 0.8 * w["expected_by_rate"], (u, w)
        for u in FAULTED:  # the delay is in the latency (one way), retransmissions in its tail
            p50 = phases["degraded"][u]["latency_ms_p50"]
            assert p50 is not None and 1000 * DELAY_S <= p50 <= 1000 * DELAY_S + 150, (u, phases["degraded"][u])
        for u in CONTROL:
            p50 = phases["degraded"][u]["latency_ms_p50"]
            assert p50 is not None and p50 < 1000 * DELAY_S, (u, phases["degraded"][u])
        # 2. partition: nothing of host-a heard, stale then lost by silence; host-b untouched
        assert part_counters["dropped"] > 0, part_counters
        assert all(phases["partition"][u]["received"] == 0 for u in FAULTED), phases["partition"]
        stale_s, lost_s, lost = figures["stale_s"], figures["lost_s"], after["lost"]
        # (ages from the watcher's receipt of the last state: the station's own may differ by a few ms)
        assert sorted(stale_s) == FAULTED and all(0.95 <= s < 2.5 for s in stale_s.values()), stale_s
        assert lost == FAULTED and min(lost_s.values()) >= 2.95 and max(lost_s.values()) < PARTITION_S, lost_s
        stall_s = figures["control_max_gap_s_from_partition"]
        # host-b's states wait for the router at most period + k * ROUTER_BLOCK_S, k = senders with a BLOCK
        # state of the UAV states' priority on its way to the cut host (protocol.zenoh_config): k = 1 here,
        # the target has a priority of its own, so 0.6 s at most. Measured 2026-12-17/18 (docs/capacity.md,
        # "Router wait"): 0.43-0.60 s in 4 runs at load 4-9, one timed-out push each time
        # the router waited; with the target at DATA 0.50-1.08 s (two waits in a row, uav-4 stale
        # once). At load 20-40 the machine alone stops every stream 1-3 s (all four UAVs stale before any
        # fault): this bound, like the no-stale one below, holds only on a machine that keeps up.
        assert stall_s < STALE_S, (
            f"host-b's states stopped {stall_s} s from the partition on (gaps {figures['control_gaps_over_0_2_s']}): "
            f"router waits of {ROUTER_BLOCK_S:g} s in a row toward the cut host (eclipse-zenoh/zenoh#1876), or a "
            "machine stall (then every stream shows it: see the phases' max_gap_s)?"
        )
        control_events = [u for k in ("uav.stale", "uav.lost") for u in figures["events_partition"].get(k, [])]
        assert not set(control_events) & set(CONTROL), (figures["events_partition"], phases["partition"])
        # 3. heal: heard again, re-admitted, all four fly the mission
        assert after["resume_s"] is not None, f"not all four active {RESUME_WAIT_S} s after the heal"
        assert sorted(after["joined"]) == lost and after["readmit_s"] is not None, after
        assert not figures["events_after_heal"].get("uav.lost"), figures["events_after_heal"]
        assert m["state"] == "running" and figures["mission_uavs"] == UAVS, m
        assert all(phases["healed"][u]["received"] > 0 for u in UAVS), phases["healed"]
