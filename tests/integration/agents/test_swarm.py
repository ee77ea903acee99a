"""`skyring swarm`: the distributed formation over real Zenoh with real agent processes.

4 vehicles in 2 host processes plus the target process, a router on a free loopback port.
Settle times must be within 15 % of `skyring sim` (the difference is the cost of real
communication: 10 Hz neighbour samples, 20 Hz zero-order-hold control).
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import threading
import time
from typing import Any

import pytest

from protocol import ENCODING, Keys
from protocol.presets import load_preset
from tests.integration.agents.conftest import host_stats
from uav_agent.swarm import Swarm, metrics_from_states

pytestmark = pytest.mark.timeout(300)


def _check_against_offline(out: dict[str, Any], ref: Any, name: str) -> None:
    print(
        f"{name}: swarm radius {out['radius_settle_s']} s vs sim {ref.radius_settle_s} s; "
        f"spacing {out['spacing_settle_s']} s vs sim {ref.spacing_settle_s} s"
    )
    for u in out["per_uav"]:
        assert abs(u["final_radius_m"] - 300.0) < 2.0
    assert out["final_spacing_error_max_deg"] < 2.0
    assert out["radius_settle_s"] == pytest.approx(ref.radius_settle_s, rel=0.15)
    assert out["spacing_settle_s"] == pytest.approx(ref.spacing_settle_s, rel=0.15)


def test_swarm_cli_ring_matches_offline(offline_reference: dict[str, Any]) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "skyring.cli",
            "swarm",
            "--preset",
            "paper-4uav-ring",
            "--hosts",
            "2",
            "--time-scale",
            "20",
            "--duration",
            "330",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        env=dict(os.environ, COLUMNS="120"),
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    out = json.loads(proc.stdout)
    assert out["slot_order"] == ["uav-1", "uav-3", "uav-2", "uav-4"]
    assert out["converged"] is True
    _check_against_offline(out, offline_reference["paper-4uav-ring"], "ring")


def _payload(m: Any) -> dict[str, Any]:
    from skyring.report import metrics_payload

    return metrics_payload(
        m.metrics,
        m.slot_ids,
        final_radius_m=m.final_radius_m,
        final_airspeed_mps=m.final_airspeed_mps,
        estimate_mps=m.estimate_mps,
    )


def test_chain_uses_local_information_only(offline_reference: dict[str, Any]) -> None:
    spec = load_preset("paper-4uav-chain")
    with Swarm(spec, hosts=2, time_scale=25.0) as swarm:
        swarm.start()
        swarm.run_until(560.0)
        assert swarm.session is not None and swarm.observer is not None
        stats = [host_stats(swarm.session, swarm.keys, f"host-{h}") for h in (1, 2)]
        with swarm.observer.lock:
            states = {k: list(v) for k, v in swarm.observer.states.items()}
    received = {uid: set(v["received"]) for s in stats for uid, v in s["vehicles"].items()}
    k = Keys()
    tgt = k.target_state("target-1")
    # chain as listed: uav-i follows uav-(i+1); uav-4 leads and listens to nobody
    assert received == {
        "uav-1": {k.uav_state("uav-2"), tgt},
        "uav-2": {k.uav_state("uav-3"), tgt},
        "uav-3": {k.uav_state("uav-4"), tgt},
        "uav-4": {tgt},
    }
    for s in stats:
        for v in s["vehicles"].values():
            assert all(n > 100 for n in v["received"].values())
        assert s["malformed"]["total"] == 0
        assert s["implausible"] == {}  # a genuine flight never trips the plausibility gate (issue 15)
    out = _payload(metrics_from_states(spec, states, mission_id=swarm.mission_id))
    _check_against_offline(out, offline_reference["paper-4uav-chain"], "chain")


GARBAGE: list[bytes] = [
    b"\x00\xff\x13garbage",
    b'{"kind": "uav_state", "v": 1, "uav_id": "uav-1", "seq": 1, "t_s": NaN}',
    b'{"kind": "uav_state", "v": 2, "uav_id": "uav-1"}',
    b'{"kind": "target_state", "v": 1, "target_id": "target-1", "seq": 0, "t_s": 1.0, "stamp_ns": 1, '
    b'"x_m": 1e999, "y_m": 0, "vx_mps": 0, "vy_mps": 0}',
    b"[" * 10_000,
    b"x" * 200_000,
]


def _spray(swarm: Swarm, stop: threading.Event, sent: dict[str, int]) -> None:
    """Publish malformed payloads on every key the agents read, and send malformed commands."""
    assert swarm.session is not None
    keys = swarm.keys
    read_keys = [keys.uav_state(u.id) for u in swarm.spec.uavs] + [keys.target_state("target-1")]
    rng = random.Random(1)
    end = time.monotonic() + 120
    while not stop.is_set() and time.monotonic() < end:
        for key in read_keys:
            payload = rng.choice([*GARBAGE, bytes(rng.getrandbits(8) for _ in range(64))])
            swarm.session.put(key, payload, encoding=ENCODING)
            sent["put"] += 1
        uid = rng.choice(swarm.spec.uavs).id
        for _ in swarm.session.get(keys.uav_cmd(uid), payload=rng.choice(GARBAGE), timeout=1.0):
            sent["get"] += 1
        time.sleep(0.05)


def test_garbage_on_every_key_is_counted_and_ignored(offline_reference: dict[str, Any]) -> None:
    spec = load_preset("paper-4uav-ring")
    sent = {"put": 0, "get": 0}
    stop = threading.Event()
    # The sprayer is the observer's session: on the authenticated bus its puts on UAV and target
    # keys are dropped before any agent (tests/integration/security). This test is about garbage
    # that does reach an agent (a faulty sender with credentials), so the bus is left open here.
    with Swarm(spec, hosts=2, time_scale=20.0, auth=False) as swarm:
        swarm.start()
        t = threading.Thread(target=_spray, args=(swarm, stop, sent), daemon=True)
        t.start()
        swarm.run_until(330.0)
        stop.set()
        t.join(timeout=10)
        assert swarm.session is not None and swarm.observer is not None
        stats = [host_stats(swarm.session, swarm.keys, f"host-{h}") for h in (1, 2)]
        with swarm.observer.lock:
            states = {k: list(v) for k, v in swarm.observer.states.items()}
        alive = [p.poll() is None for p in swarm.host_procs]
    assert all(alive), "an agent host died on garbage"
    assert sent["put"] > 200 and sent["get"] > 20  # every malformed command got an error reply
    sources = {src for s in stats for src in s["malformed"]["by_source"]}
    k = swarm.keys
    # ring order 1, 3, 2, 4: each vehicle counted garbage on both neighbours' keys, the target and its cmd
    for uid, nbs in {
        "uav-1": ("uav-4", "uav-3"),
        "uav-3": ("uav-1", "uav-2"),
        "uav-2": ("uav-3", "uav-4"),
        "uav-4": ("uav-2", "uav-1"),
    }.items():
        for nb in nbs:
            assert f"{uid}<-{k.uav_state(nb)}" in sources
        assert f"{uid}<-{k.target_state('target-1')}" in sources
    assert any(src.endswith("<-cmd") for src in sources)
    # local information only, ring: exactly the two neighbours' states (and the target track)
    received = {uid: set(v["received"]) for s in stats for uid, v in s["vehicles"].items()}
    assert received == {
        uid: {k.uav_state(a), k.uav_state(b), k.target_state("target-1")}
        for uid, (a, b) in {
            "uav-1": ("uav-4", "uav-3"),
            "uav-3": ("uav-1", "uav-2"),
            "uav-2": ("uav-3", "uav-4"),
            "uav-4": ("uav-2", "uav-1"),
        }.items()
    }
    assert sum(s["malformed"]["total"] for s in stats) > 500
    assert all(s["implausible"] == {} for s in stats)  # garbage is malformed, never a plausible-looking state
    out = _payload(metrics_from_states(spec, states, mission_id=swarm.mission_id))
    _check_against_offline(out, offline_reference["paper-4uav-ring"], "ring under garbage")


def test_kill_9_host_tokens_vanish_and_survivors_degrade() -> None:
    spec = load_preset("paper-4uav-ring")
    with Swarm(spec, hosts=2, time_scale=10.0) as swarm:
        swarm.start()
        swarm.run_until(30.0)
        obs = swarm.observer
        assert obs is not None
        victim = swarm.host_procs[1]
        dead = swarm.host_ids[1]  # uav-2, uav-4
        survivors = swarm.host_ids[0]  # uav-1, uav-3: each has a neighbour on the dead host
        t_kill = time.monotonic()
        victim.kill()
        victim.wait(timeout=5)
        end = t_kill + 10.0
        while time.monotonic() < end and any(obs.alive.get(u) for u in dead):
            time.sleep(0.02)
        with obs.lock:
            gone = {u: obs.changed_mono.get(u, math.inf) - t_kill for u in dead}
        assert all(not obs.alive.get(u) for u in dead)
        assert all(dt < 3.0 for dt in gone.values()), gone
        time.sleep(2.5)  # > staleness limit (1 s wall) + a publish period
        before = {u: obs.latest()[u] for u in survivors}
        time.sleep(1.0)
        after = {u: obs.latest()[u] for u in survivors}
    for u in survivors:
        assert after[u].degraded, f"{u} should report degraded neighbour data"
        assert after[u].mode == "tracking"
        assert after[u].seq > before[u].seq  # still publishing
        assert math.hypot(after[u].x_m - before[u].x_m, after[u].y_m - before[u].y_m) > 50.0  # still flying
        assert after[u].range_m is not None and abs(after[u].range_m - 300.0) < 100.0
