"""WebSocket abuse against a live ``skyring serve`` with a real fleet (issue 13 item 8).

A 16-UAV ring flies on one ``skyring agent`` host (160 states/s; a 16-UAV state frame is ~8 kB, 10 a
second per subscriber) with ``skyring target``; the server runs with ``SKYRING_WS_QUEUE_SIZE=32``
(default 256: the bound counts messages, so a smaller one fills within this test's seconds). Alongside
a healthy client (:class:`~tests.resilience.ws_clients.HealthyClient`, state channel), for ~16 s:

* a *never-reader*: subscribed to every channel of the mission on a socket with a 4 KiB receive
  buffer, it never reads, and it asks for a ``pong`` 20 times a second (under the flood limit);
* a *slow reader*: the same subscription and socket, it reads one frame a second;
* *flooders*: every 3 s a new client sends up to 1000 pings as fast as it can;
* one client sends a message over ``SKYRING_WS_MAX_MESSAGE_BYTES``.

Asserted (docs/api.md, WebSocket and Prometheus metrics): the server's RSS grows by at most 50 MiB;
each flooder is closed with 1008 and the oversize client with 1009; the never-reader and the slow
reader are not closed but get ``dropped`` notices (state frames among them; the never-reader's pongs
too); ``skyring_ws_dropped_total`` grew by exactly the state, metrics and event frames those notices
report — so the pongs dropped for the never-reader and for the flooders are not in it (issue 15) — and
``skyring_ws_replies_dropped_total`` by at least the pongs the notices report. The healthy client keeps
receiving frames at >= half its baseline rate with a p99 latency under 2 s; its exact p99 before and
during the abuse, and whether the second is within +50 % of the first, are in the RESILIENCE line.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed

from protocol.presets import load_preset
from tests.integration.system.conftest import System, wait_until
from tests.resilience.ws_clients import HealthyClient, RawClient, open_ws

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

N_UAVS = 64
QUEUE_SIZE = 32
MAX_MESSAGE_BYTES = 64 * 1024
BASELINE_S = 6.0
ABUSE_S = 16.0
FLOOD_EVERY_S = 3.0
FLOOD_MESSAGES = 1000
RSS_LIMIT_MIB = 50.0
REPLY_OPS = frozenset({"pong", "error", "subscribed", "server_info"})
"""Replies to a client's own messages: their drops go to skyring_ws_replies_dropped_total."""


def ring_spec(n: int) -> dict[str, Any]:
    """The paper's ring (preset ``paper-4uav-ring``) with ``n`` UAVs on a 600 m circle, 40 m apart in altitude."""
    spec: dict[str, Any] = json.loads(load_preset("paper-4uav-ring").model_dump_json())
    spec["name"] = f"abuse-{n}uav-ring"
    spec["uavs"] = [
        {
            "id": f"uav-{i + 1}",
            "position_m": [600.0 * math.cos(2 * math.pi * i / n), 600.0 * math.sin(2 * math.pi * i / n)],
            "heading_rad": 2 * math.pi * i / n + math.pi / 2,
            "altitude_m": 100.0 + 40.0 * i,
        }
        for i in range(n)
    ]
    return spec


@pytest.fixture(scope="module")
def flying(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[System, str]]:
    system = System(Path(tmp_path_factory.mktemp("ws-abuse")))
    try:
        system.serve({"SKYRING_WS_QUEUE_SIZE": str(QUEUE_SIZE)})
        spec = ring_spec(N_UAVS)
        spec_path = system.workdir / "ring.json"
        spec_path.write_text(json.dumps(spec))
        ids = [u["id"] for u in spec["uavs"]]
        system.target()
        system.agents(spec_path, {"host-a": ids})

        def links() -> dict[str, Any]:
            return {u["uav_id"]: u for u in system.api("GET", "/api/v1/uavs")["uavs"]}

        assert wait_until(lambda: all(links().get(u, {}).get("link") == "active" for u in ids), 60), system.all_logs()
        mission_id: str = system.api("POST", "/api/v1/missions", spec)["id"]
        system.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": 1.0})
        assert wait_until(lambda: all(links()[u]["mode"] == "tracking" for u in ids), 30), system.all_logs()
        yield system, mission_id
    finally:
        for name in reversed(list(system.procs)):
            system.stop(name)


def metrics(system: System) -> dict[str, float]:
    out: dict[str, float] = {}
    for line in httpx.get(system.base + "/metrics", timeout=10).text.splitlines():
        if line.startswith("skyring_ws_"):
            name, value = line.split()
            out[name] = float(value)
    return out


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f"no VmRSS for {pid}")


class Sampler:
    """The largest RSS of ``pid`` (MiB), sampled every 0.25 s on a thread until :meth:`stop`."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.max_mib = rss_mib(pid)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            self.max_mib = max(self.max_mib, rss_mib(self.pid))

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(timeout=5)
        return self.max_mib


def subscribe(client: RawClient, mission_id: str) -> None:
    client.send_text(json.dumps({"op": "subscribe", "mission_id": mission_id}))


def flood(system: System) -> dict[str, Any]:
    """One flooder: pings as fast as it can, at most :data:`FLOOD_MESSAGES`; its close code and count."""
    ws = open_ws(system, close_timeout=2)  # the server stops reading it: do not wait 10 s for the handshake
    sent, code = 0, None
    t0 = time.monotonic()
    try:
        for _ in range(FLOOD_MESSAGES):
            ws.send('{"op": "ping"}')
            sent += 1
        for _ in range(10 * FLOOD_MESSAGES):  # everything sent: read until the server closes
            ws.recv(timeout=5)
    except (ConnectionClosed, TimeoutError) as e:
        if isinstance(e, ConnectionClosed) and e.rcvd is not None:
            code = e.rcvd.code
    finally:
        ws.close()
    return {"code": code, "sent": sent, "closed_after_s": round(time.monotonic() - t0, 2)}


def oversize(system: System) -> int | None:
    ws = open_ws(system)
    try:
        ws.send(json.dumps({"op": "ping", "pad": "x" * (MAX_MESSAGE_BYTES + 1)}))
        for _ in range(1000):
            ws.recv(timeout=10)
    except ConnectionClosed as e:
        return e.rcvd.code if e.rcvd is not None else None
    finally:
        ws.close()
    return None


def notices(messages: list[dict[str, Any]]) -> Counter[str]:
    """Dropped messages by kind in ``messages``' ``dropped`` notices."""
    out: Counter[str] = Counter()
    for m in messages:
        if m["op"] == "dropped":
            assert m["count"] == sum(m["kinds"].values()), m
            out.update(m["kinds"])
    return out


def drain(client: RawClient, mission_id: str) -> list[dict[str, Any]]:
    """Read everything waiting, then unsubscribe (no frame is queued for it any more) and ping, and
    read until the server has been quiet for 1 s: every drop of this client has been reported then."""
    got = client.read_messages(3.0)
    client.send_text(json.dumps({"op": "unsubscribe", "mission_id": mission_id}))
    client.send_text('{"op": "ping"}')
    for _ in range(30):  # <= 30 s
        more = client.read_messages(1.0)
        if not more:
            break
        got += more
    return got


def test_ws_abuse_is_bounded_and_the_healthy_client_keeps_its_frames(
    flying: tuple[System, str], resilience_report: Callable[[dict[str, Any]], str]
) -> None:
    system, mission_id = flying
    pid = system.procs["server"].pid
    healthy = HealthyClient(system, mission_id)
    stop = threading.Event()
    floods: list[dict[str, Any]] = []
    slow_got: list[dict[str, Any]] = []
    pings = 0
    clients: list[RawClient] = []

    def ask_without_reading() -> None:
        nonlocal pings
        while not stop.wait(0.05):  # 20 a second, under the flood limit of 50
            never.send_text('{"op": "ping"}')
            pings += 1

    def read_slowly() -> None:
        while not stop.wait(1.0):
            slow_got.extend(slow.read_messages(2.0, limit=1))

    def flooders() -> None:
        while not stop.wait(FLOOD_EVERY_S):
            floods.append(flood(system))

    try:
        time.sleep(BASELINE_S)
        t_base0, t_abuse0 = time.monotonic() - BASELINE_S, time.monotonic()
        before, rss0 = metrics(system), rss_mib(pid)
        sampler = Sampler(pid)
        # connected now: the server's keepalive (a ping every 20 s, 20 s to answer) closes a client
        # that has not read for ~40 s; these two read again (and answer it) after ABUSE_S < 40 s
        never, slow = RawClient(system.http_port, rcvbuf=4096), RawClient(system.http_port, rcvbuf=4096)
        clients += [never, slow]
        for client in (never, slow):
            subscribe(client, mission_id)
        threads = [threading.Thread(target=f, daemon=True) for f in (ask_without_reading, read_slowly, flooders)]
        for t in threads:
            t.start()
        time.sleep(ABUSE_S / 2)
        too_big = oversize(system)
        time.sleep(ABUSE_S / 2)
        stop.set()
        for t in threads:
            t.join(timeout=30)
        t_abuse1 = time.monotonic()
        rss_max = sampler.stop()
        never_got = drain(never, mission_id)
        slow_got += drain(slow, mission_id)
        after = metrics(system)
    finally:
        stop.set()
        healthy.close()
        for client in clients:
            client.close()

    baseline, abused = healthy.window(t_base0, t_abuse0), healthy.window(t_abuse0, t_abuse1)
    dropped = notices(never_got) + notices(slow_got) + healthy.dropped
    d = {k.removeprefix("skyring_ws_"): after[k] - before[k] for k in after if k.endswith("_total")}
    data_drops = sum(n for op, n in dropped.items() if op not in REPLY_OPS)
    reply_drops = sum(n for op, n in dropped.items() if op in REPLY_OPS)
    figures = {
        "test": "ws_abuse",
        "uavs": N_UAVS,
        "queue_size": QUEUE_SIZE,
        "abuse_s": round(t_abuse1 - t_abuse0, 1),
        "rss_mib": {"before": round(rss0, 1), "max": round(rss_max, 1), "growth": round(rss_max - rss0, 1)},
        "healthy_baseline": baseline,
        "healthy_during_abuse": abused,
        "healthy_p99_within_50pct": (
            abused["latency_p99_ms"] is not None
            and baseline["latency_p99_ms"] is not None
            and abused["latency_p99_ms"] <= 1.5 * baseline["latency_p99_ms"]
        ),
        "notices": dict(sorted(dropped.items())),
        "never_reader_pings": pings,
        "slow_reader_messages": len(slow_got),
        "bytes_read_after_abuse": {"never_reader": never.bytes_read, "slow_reader": slow.bytes_read},
        "metrics_delta": d,
        "flooders": floods,
        "oversize_close": too_big,
        "crashes": 0,
        "load_1m": os.getloadavg()[0],
    }
    resilience_report(figures)

    assert system.procs["server"].poll() is None and rss_max - rss0 <= RSS_LIMIT_MIB, figures
    assert floods and all(f["code"] == 1008 for f in floods), floods
    assert too_big == 1009
    assert never.close_code is None and slow.close_code is None, (never.close_code, slow.close_code)
    assert notices(never_got)["state"] > 0 and notices(slow_got)["state"] > 0, figures
    assert notices(never_got)["pong"] > 0, figures  # it asked faster than it read
    assert d["dropped_total"] == data_drops, figures  # no pong, ack or error among them (issue 15)
    assert d["replies_dropped_total"] >= reply_drops > 0, figures
    assert d["events_dropped_total"] == sum(dropped[op] for op in ("event", "station_event")), figures
    assert healthy.closed is None and not healthy.dropped, (healthy.closed, healthy.dropped)
    assert abused["rate_hz"] >= 0.5 * baseline["rate_hz"], figures
    assert abused["latency_p99_ms"] is not None and abused["latency_p99_ms"] < 2000.0, figures
    assert abused["max_gap_s"] is not None and abused["max_gap_s"] < 3.0, figures
