"""Soak benchmark of the deployed topology with a fault every minute (issue 13). Prints one JSON object.

The deployed topology as local processes (docs/operations.md): a private PostgreSQL cluster
(``initdb``/``pg_ctl`` on a free loopback port, as in tests/resilience/conftest.py), ``skyring
router``, ``skyring serve`` in client mode to it, and ``--hosts`` ``skyring agent`` hosts flying
``--uavs`` vehicles at 10 Hz in ring missions of at most ``--per-mission`` UAVs, each mission's UAVs
spread over every host (so a lost host shrinks a mission, it does not end it). The bus is
authenticated as a deployment's would be (``skyring bus-credentials``: an identity per process,
each host's own UAVs; docs/operations.md, bus security), so its QoS is the deployed one too (states
toward the agent hosts are not waited for, docs/wire.md §5); ``--insecure-bus`` runs it open, as
the runs of 2026-12-18 03:11–04:36 UTC did.

Every ``--fault-every-s`` (default 60 s) for ``--minutes`` (default 10) it injects the next fault
of ``--faults``, in turn:

- ``agent_kill``: kill -9 the last agent host; respawned once the station saw its UAVs lost;
- ``agent_stop``: SIGSTOP the last agent host for 5 s, then SIGCONT;
- ``server_kill``: kill -9 ``skyring serve`` (and its storage worker), respawned at once;
- ``router_restart``: kill -9 ``skyring router``, restarted after 5 s;
- ``pg_restart``: ``pg_ctl -m immediate stop``, started again after 5 s;
- ``partition``: every packet between the last agent host's network namespace and the router
  dropped for 15 s, then healed;
- ``loss``: 5 % of the TCP packets between the last agent host's namespace and the router
  dropped, each way at random, for 30 s, then cleared.

The two network faults need the agent hosts in network namespaces (tests/resilience/netns.py):
when ``--faults`` names one of them, and only then, the bench makes one namespace per host,
linked to the root namespace by a veth pair with a /30 of 10.213.0.0/16; the router listens on
loopback and on the root side of each link, and each host runs in its namespace as a Zenoh
*client* of the router (a Zenoh 1.10 router relays nothing between peers that cannot link to
each other; tests/resilience/test_network_faults.py). The faults are the nft table of
:class:`~tests.resilience.netns.NetHost` inside the victim's namespace (``partition()``,
``lose(5)``, ``heal()``). It needs root, ``ip``, ``nft``, ``ss`` and ``/dev/net/tun``; without them
such a run exits 2 with the reason. Every namespace (with its veth pair and nft table) is deleted
when the bench ends, on an error, Ctrl-C or SIGTERM too (not on SIGKILL: ``ip netns list`` shows
``sky-<pid>-h<n>`` left over, ``ip netns del`` removes them).

For each fault it reports ``detect_s`` (fault to the first poll at which the station shows it:
an affected UAV not ``active``, or ``/readyz`` not 200 / not answering), ``heal_s`` (when the
fault was undone) and ``resume_s`` (heal to the first poll at which ``/readyz`` is 200, every
vehicle is ``active`` and as many missions run as before the fault), and ``lost_by_seq``: samples
missing from the store by seq over the fault's minute (the sum of every UAV's seq gaps between
consecutive stored samples; a restarted host starts its seqs again and opens no gap), and
``most_stale`` / ``most_lost``: the most UAVs the station showed stale / lost at one poll from the
fault until resumed (a PostgreSQL restart should leave both 0: the fleet stays live),
``writer_dropped`` (the samples the station's writer dropped over the fault's minute, from
``skyring_telemetry_dropped_total``; None across a server kill, whose counters start again) and
``writer_queue_max`` (the deepest writer queue seen at a poll), and
``events``: the ``uav.stale``, ``uav.lost`` and ``uav.active`` events the station stored, stamped
over the fault's minute, for the victim host's UAVs and the others apart, and the
``mission.aborted`` ones. A network fault also reports ``nft``: the packets its rules saw and
dropped (the self-check that the fault is what it says), and ``victim_window``: of the victim
host's UAVs, the states stored with a receipt time from the fault to its heal against those
expected by seq (first to last seq stored in the window) and by the publish rate
(:data:`STATE_HZ`). It also reports RSS (MiB) and open fds of every process (the storage worker
and PostgreSQL's postmaster included) at start, max and end, the samples the hosts published
(their final count; a missing count fails the run) against the rows stored, the
``mission.aborted`` events from the first fault to the last one's end, and the machine's
calibration before and after.

    python bench/soak.py                       # 10 min, 1000 UAVs, 2 hosts, every fault (as root)
    python bench/soak.py --minutes 3 --uavs 200 --faults agent_stop,router_restart
    python bench/soak.py --minutes 2 --uavs 40 --fault-every-s 30 --faults partition,loss   # as root

Needs root (PostgreSQL runs as ``postgres``) or a user that may run ``initdb``. Not a test: the
figures move with the machine's load; docs/operations.md has dated runs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # tests.resilience.conftest: the private PostgreSQL cluster

from calibrate import calibration  # noqa: E402  (bench/: this script's directory)
from pipeline import (  # noqa: E402
    TOKEN,
    Procs,
    _children,
    _final_published,
    fleet_specs,
    parse_metrics,
    require_counts,
    rss_mb,
)

from tests.resilience.netns import NetHost, create_net_host, netns_unavailable, run  # noqa: E402

NET_FAULTS = ("partition", "loss")
"""The faults made on an agent host's network namespace: only these need namespaces."""
FAULTS = ("agent_kill", "agent_stop", "server_kill", "router_restart", "pg_restart", *NET_FAULTS)
DOWN_S = 5.0
"""How long a stopped host, router or database stays down (s)."""
PARTITION_S = 15.0
"""How long the victim's namespace is cut from the router (s; issue 13)."""
LOSS_S = 30.0
"""How long the victim's namespace loses packets (s; issue 13)."""
LOSS_PERCENT = 5
"""The share of TCP packets dropped each way during ``loss`` (%)."""
STATE_HZ = 10.0
"""States per UAV per wall second: ``skyring agent``'s default ``--publish-hz`` at time scale 1."""
LINK_EVENTS = ("uav.stale", "uav.lost", "uav.active", "mission.aborted")
POLL_S = 0.25
WRITER_METRICS = ("dropped_total", "written_total", "queue_depth")
"""What :meth:`Deployment.writer_counters` reads of the station's ``skyring_telemetry_*`` metrics."""
RESUME_TIMEOUT_S = 50.0


def log(msg: str) -> None:
    sys.stderr.write(f"[soak {time.strftime('%H:%M:%S')}] {msg}\n")
    sys.stderr.flush()


def open_fds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return 0


class Deployment:
    """The processes of the module docstring, and the station seen through its API."""

    def __init__(self, workdir: Path, pg: Any, hosts: int, *, netns: bool = False, bus_auth: bool = True) -> None:
        import httpx

        from protocol.zenoh_config import free_loopback_port

        self.workdir = workdir
        self.pg = pg
        self.procs = Procs(workdir)
        self.http_port = free_loopback_port()
        self.zenoh_port = free_loopback_port()
        self.host_ids = [f"soak-host-{h + 1}" for h in range(hosts)]
        self.netns = netns
        self.bus_auth = bus_auth
        self.bus: dict[str, Path] = {}
        """Each process's credentials file by user (empty on an open bus), from :meth:`issue_bus`."""
        self.net: dict[str, NetHost] = {}
        """Each agent host's namespace (empty unless ``netns``), filled by :meth:`make_namespaces`."""
        self.client = httpx.Client(
            base_url=f"http://127.0.0.1:{self.http_port}", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0
        )
        self.peak: dict[str, dict[str, float]] = {}
        self.first: dict[str, dict[str, float]] = {}
        self.last: dict[str, dict[str, float]] = {}

    @property
    def router(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    # -- network namespaces ---------------------------------------------------------------
    def make_namespaces(self) -> None:
        """One namespace per agent host (``sky-<pid>-h<n>``), kept in :attr:`net` as each is made
        so that :meth:`remove_namespaces` finds them all, also after a failure half-way."""
        for h, host in enumerate(self.host_ids):
            self.net[host] = create_net_host(f"h{h + 1}")
            log(f"{host} in namespace {self.net[host].name} ({self.net[host].ns_ip} -> {self.net[host].root_ip})")

    def remove_namespaces(self) -> None:
        """Delete every namespace made (its processes, veth pair and nft table go with it) and
        log any that is still listed afterwards."""
        for ns in self.net.values():
            with contextlib.suppress(Exception):
                ns.delete()
        if not self.net:
            return
        try:
            listed = run(["ip", "netns", "list"]) + run(["ip", "-br", "link"])
        except RuntimeError as e:
            log(f"cannot list what is left of the namespaces: {e}")
            return
        left = [name for ns in self.net.values() for name in (ns.name, ns.root_if) if name in listed]
        log(f"namespaces or links not removed: {', '.join(left)}" if left else f"{len(self.net)} namespaces removed")

    # -- processes ------------------------------------------------------------------------
    def issue_bus(self) -> None:
        """Credentials for the router, the station, its storage worker and each host (its UAVs: those
        of its placement spec, :func:`place_specs`), unless the bus is open."""
        if not self.bus_auth:
            return
        from protocol.bus_auth import Identity, issue

        def uavs(host: str) -> tuple[str, ...]:
            return tuple(u["id"] for u in json.loads((self.workdir / f"{host}.json").read_text())["uavs"])

        hosts = [Identity(h, "agent", uav_ids=uavs(h), host_id=h) for h in self.host_ids]
        fixed = [Identity("router", "router"), Identity("station", "station"), Identity("storage", "storage")]
        self.bus = issue(self.workdir / "bus", [*fixed, *hosts])

    def _bus_args(self, user: str) -> list[str]:
        return ["--credentials", str(self.bus[user])] if self.bus else ["--insecure-bus"]

    def start_router(self) -> None:
        """``skyring router`` on loopback and, with namespaces, on the root side of each link."""
        listen = [self.router, *(ns.endpoint(self.zenoh_port) for ns in self.net.values())]
        argv = [sys.executable, "-m", "skyring.cli", "router", *self._bus_args("router")]
        self.procs.spawn("router", argv + [a for e in listen for a in ("--listen", e)])

    def start_server(self) -> None:
        env = {
            "SKYRING_DATABASE_URL": self.pg.url,
            "SKYRING_ZENOH_CONNECT": json.dumps([self.router]),
            "SKYRING_ADMIN_TOKEN": TOKEN,
        }
        if self.bus:
            env |= {
                "SKYRING_ZENOH_AUTH": "true",
                "SKYRING_ZENOH_CREDENTIALS_FILE": str(self.bus["station"]),
                "SKYRING_ZENOH_STORAGE_CREDENTIALS_FILE": str(self.bus["storage"]),
            }
        else:
            env["SKYRING_ZENOH_AUTH"] = "false"
        argv = [sys.executable, "-m", "skyring.cli", "serve", "--port", str(self.http_port), "--log-level", "warning"]
        self.procs.spawn("server", argv, env=env)

    def start_host(self, host: str) -> None:
        """``skyring agent`` with ``host``'s UAVs: a peer on loopback, or a client of the router
        inside its namespace (module docstring)."""
        ns = self.net.get(host)
        wrap: list[str] = []
        link = ["--connect", self.router]
        if ns is not None:
            wrap, link = ns.wrap, ["--connect", ns.endpoint(self.zenoh_port), "--mode", "client"]
        argv = [*wrap, sys.executable, "-m", "skyring.cli", "agent", "--from-spec", str(self.workdir / f"{host}.json"),
                "--host-id", host, *link, *self._bus_args(host)]  # fmt: skip
        self.procs.spawn(host, argv)

    def kill(self, name: str) -> None:
        proc = self.procs.procs[name]
        kids = _children(proc.pid)
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGKILL)
        for pid in kids:  # the storage worker dies with its station, as a container would take it
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=30)

    def pids(self) -> dict[str, int]:
        out = dict(self.procs._pids())
        pm = self.pg.data / "postmaster.pid"
        with contextlib.suppress(OSError, ValueError):
            out["postgres"] = int(pm.read_text().split()[0])
        return out

    def sample_resources(self) -> None:
        for name, pid in self.pids().items():
            now = {"rss_mb": round(rss_mb(pid), 1), "fds": float(open_fds(pid))}
            if now["rss_mb"] == 0:
                continue  # gone between the listing and the read
            self.first.setdefault(name, now)
            self.last[name] = now
            peak = self.peak.setdefault(name, dict(now))
            for k, v in now.items():
                peak[k] = max(peak[k], v)

    # -- the station's view ---------------------------------------------------------------
    def api(self, method: str, path: str, body: Any = None, attempts: int = 20) -> Any:
        for attempt in range(attempts):
            try:
                r = self.client.request(method, path, json=body)
            except Exception:
                if attempt == attempts - 1:
                    raise
                time.sleep(1.0)
                continue
            if r.status_code < 500:
                break
            time.sleep(1.0)
        if r.status_code >= 400:
            raise RuntimeError(f"{method} {path}: {r.status_code} {r.text[:300]}")
        return r.json() if r.content else None

    def start_mission(self, mission_id: str) -> None:
        """Start a mission; a start whose answer timed out on a loaded machine and whose retry is
        refused as already running (409) has started it."""
        try:
            self.api("POST", f"/api/v1/missions/{mission_id}/start", {"time_scale": 1})
        except RuntimeError:
            if self.api("GET", f"/api/v1/missions/{mission_id}")["state"] != "running":
                raise

    def view(self) -> tuple[bool, dict[str, str], int]:
        """(``/readyz`` is 200, link by UAV, running missions); a station that does not answer is
        (False, {}, -1)."""
        try:
            ready = self.client.get("/readyz", timeout=3.0).status_code == 200
            uavs = self.client.get("/api/v1/uavs", timeout=5.0)
            missions = self.client.get("/api/v1/missions", timeout=5.0)
        except Exception:
            return False, {}, -1
        if uavs.status_code != 200 or missions.status_code != 200:
            return False, {}, -1
        links = {u["uav_id"]: u.get("link", "") for u in uavs.json()["uavs"]}
        running = sum(1 for m in missions.json()["missions"] if m.get("state") == "running")
        return ready, links, running

    def writer_counters(self) -> dict[str, float]:
        """The station's telemetry writer from ``/metrics``: ``dropped_total`` (samples it dropped: queue
        full, a batch failed twice, shutting down), ``written_total`` and ``queue_depth``; empty if the
        station does not answer."""
        try:
            r = self.client.get("/metrics", timeout=3.0)
        except Exception:
            return {}
        if r.status_code != 200:
            return {}
        m = parse_metrics(r.text)
        return {k: m[f"telemetry_{k}"] for k in WRITER_METRICS if f"telemetry_{k}" in m}

    def wait_ready(self, timeout_s: float = 120.0) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self.procs.procs["server"].poll() is not None:
                raise RuntimeError(f"server exited: {self.procs.log_tail('server')}")
            with contextlib.suppress(Exception):
                if self.client.get("/readyz", timeout=2.0).status_code == 200:
                    return time.monotonic() - t0
            time.sleep(0.1)
        raise RuntimeError(f"server not ready in {timeout_s} s: {self.procs.log_tail('server')}")


def seq_gaps(engine: Any, since_ns: int, until_ns: int) -> int:
    """Samples missing by seq before the rows the station received in ``[since_ns, until_ns)``
    (module docstring): each row's gap to the UAV's previous row, received up to a minute earlier."""
    from sqlalchemy import text

    sql = text(
        "SELECT coalesce(sum(gap), 0) FROM (SELECT received_ns, seq - lag(seq) OVER (PARTITION BY uav_id"
        " ORDER BY received_ns, seq) - 1 AS gap FROM telemetry WHERE received_ns >= :lead AND received_ns < :b) g"
        " WHERE gap > 0 AND received_ns >= :a"
    )
    params = {"lead": since_ns - 60_000_000_000, "a": since_ns, "b": until_ns}
    with engine.connect() as conn:
        return int(conn.execute(sql, params).scalar_one())


def writer_dropped(before: dict[str, float], after: dict[str, float]) -> int | None:
    """The samples the station's writer dropped over a fault's minute (``dropped_total`` after minus
    before); None when a figure is missing or the station restarted meanwhile (its ``written_total``
    went back: what its predecessor dropped after the first reading is not known)."""
    keys = ("dropped_total", "written_total")
    if any(k not in before or k not in after for k in keys) or after["written_total"] < before["written_total"]:
        return None
    return int(after["dropped_total"] - before["dropped_total"])


def _rows(engine: Any, sql: str, params: dict[str, Any]) -> list[Any]:
    """The rows ``sql`` returns with ``params``, a list parameter bound as the list of an ``IN``."""
    from sqlalchemy import bindparam, text

    lists: list[Any] = [bindparam(k, expanding=True) for k, v in params.items() if isinstance(v, list)]
    with engine.connect() as conn:
        return list(conn.execute(text(sql).bindparams(*lists), params).all())


def link_events(engine: Any, since_ns: int, until_ns: int, victim_uavs: set[str]) -> dict[str, Any]:
    """The events of :data:`LINK_EVENTS` the station stored stamped in ``[since_ns, until_ns)``:
    the UAV events counted by type for the victim host's UAVs and for the others apart (a machine
    that stalls every stream shows in ``others``), and ``mission.aborted``."""
    rows = _rows(
        engine,
        "SELECT type, detail->>'uav_id', count(*) FROM events WHERE stamp_ns >= :a AND stamp_ns < :b"
        " AND type IN :types GROUP BY 1, 2",
        {"a": since_ns, "b": until_ns, "types": list(LINK_EVENTS)},
    )
    uav_types = [t for t in LINK_EVENTS if t.startswith("uav.")]
    out: dict[str, Any] = {"victim": dict.fromkeys(uav_types, 0), "others": dict.fromkeys(uav_types, 0)}
    out["mission.aborted"] = 0
    for kind, uav_id, n in rows:
        if kind == "mission.aborted":
            out[kind] += int(n)
        else:
            out["victim" if uav_id in victim_uavs else "others"][kind] += int(n)
    return out


def victim_window(engine: Any, uav_ids: set[str], since_ns: int, until_ns: int) -> dict[str, Any]:
    """The states of ``uav_ids`` stored with a receipt time in ``[since_ns, until_ns)`` against those
    expected by seq (per UAV, its first to last seq stored in the window) and by the rate (every UAV
    :data:`STATE_HZ` states a wall second); the ratios are None when nothing is expected."""
    rows = _rows(
        engine,
        "SELECT count(*), max(seq) - min(seq) + 1 FROM telemetry"
        " WHERE received_ns >= :a AND received_ns < :b AND uav_id IN :ids GROUP BY uav_id",
        {"a": since_ns, "b": until_ns, "ids": sorted(uav_ids)},
    )
    received = sum(int(r[0]) for r in rows)
    by_seq = sum(int(r[1]) for r in rows)
    by_rate = round(STATE_HZ * (until_ns - since_ns) * 1e-9 * len(uav_ids))
    return {
        "window_s": round((until_ns - since_ns) * 1e-9, 2),
        "uavs": len(uav_ids),
        "uavs_heard": len(rows),
        "received": received,
        "expected_by_seq": by_seq,
        "expected_by_rate": by_rate,
        "ratio_by_seq": round(received / by_seq, 4) if by_seq else None,
        "ratio_by_rate": round(received / by_rate, 4) if by_rate else None,
    }


def stored_rows(engine: Any) -> int:
    from sqlalchemy import text

    with engine.connect() as conn:
        return int(conn.execute(text("SELECT count(*) FROM telemetry")).scalar_one())


def place_specs(dep: Deployment, specs: list[dict[str, Any]]) -> None:
    """One placement spec per host: the i-th UAV of every mission on host ``i % hosts``."""
    hosts = dep.host_ids
    for h, host in enumerate(hosts):
        mine = [u for s in specs for i, u in enumerate(s["uavs"]) if i % len(hosts) == h]
        (dep.workdir / f"{host}.json").write_text(json.dumps(dict(specs[0], name=f"place-{host}", uavs=mine)))


class Fault:
    """One fault: inject it, undo it, and say which UAVs it silences."""

    def __init__(self, kind: str, dep: Deployment) -> None:
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}")
        if kind in NET_FAULTS and dep.host_ids[-1] not in dep.net:
            raise ValueError(f"fault {kind!r} needs the agent hosts in namespaces (Deployment(netns=True))")
        self.kind = kind
        self.dep = dep
        self.victim = dep.host_ids[-1]
        self.counters: dict[str, int] | None = None
        """A network fault's nft counters (packets seen / dropped) read just before its heal."""

    def inject(self) -> None:
        d = self.dep
        if self.kind == "agent_kill":
            d.kill(self.victim)
        elif self.kind == "agent_stop":
            os.kill(d.procs.procs[self.victim].pid, signal.SIGSTOP)
        elif self.kind == "server_kill":
            d.kill("server")
        elif self.kind == "router_restart":
            d.kill("router")
        elif self.kind == "pg_restart":
            d.pg.stop("immediate")
        elif self.kind == "partition":
            d.net[self.victim].partition()
        elif self.kind == "loss":
            d.net[self.victim].lose(LOSS_PERCENT)

    def heal(self) -> None:
        d = self.dep
        if self.kind == "agent_kill":
            d.start_host(self.victim)
        elif self.kind == "agent_stop":
            os.kill(d.procs.procs[self.victim].pid, signal.SIGCONT)
        elif self.kind == "server_kill":
            d.start_server()
        elif self.kind == "router_restart":
            d.start_router()
        elif self.kind == "pg_restart":
            d.pg.start()
        elif self.kind in NET_FAULTS:
            ns = d.net[self.victim]
            with contextlib.suppress(RuntimeError, ValueError, KeyError):  # a figure: the heal matters more
                self.counters = ns.fault_counters()
            ns.heal()

    def heal_after_s(self) -> float:
        """When to undo it: at once for a killed server, after PARTITION_S / LOSS_S for the network
        faults, after DOWN_S for the others (a killed host is respawned after the station saw its
        UAVs lost, at most 15 s)."""
        after = {"server_kill": 0.0, "agent_kill": 15.0, "partition": PARTITION_S, "loss": LOSS_S}
        return after.get(self.kind, DOWN_S)

    def visible(self, ready: bool, links: dict[str, str], victim_uavs: set[str]) -> bool:
        """Whether the station shows the fault: an affected UAV not ``active`` (a fault of the
        victim host or its link), or ``/readyz`` not 200 (the others)."""
        if self.kind in ("agent_kill", "agent_stop", *NET_FAULTS):
            return any(links.get(u, "active") != "active" for u in victim_uavs)
        return not ready


def run_fault(dep: Deployment, fault: Fault, victim_uavs: set[str], missions_before: int) -> dict[str, Any]:
    """Inject, watch, heal, watch; the figures of the module docstring (s since the fault)."""
    _, links_before, _ = dep.view()
    writer_before = dep.writer_counters()
    queue_max = writer_before.get("queue_depth")
    t0 = time.monotonic()
    t0_ns = time.time_ns()
    fault.inject()
    detect_s: float | None = None
    healed_at: float | None = None
    heal_ns: int | None = None
    resume_s: float | None = None
    worst: dict[str, int] = {"stale": 0, "lost": 0}  # the most UAVs in each state at one poll
    while time.monotonic() - t0 < fault.heal_after_s() + RESUME_TIMEOUT_S:
        now = time.monotonic() - t0
        ready, links, running = dep.view()
        for k in worst:
            worst[k] = max(worst[k], sum(1 for v in links.values() if v == k))
        depth = dep.writer_counters().get("queue_depth")
        if depth is not None and (queue_max is None or depth > queue_max):
            queue_max = depth
        if detect_s is None and fault.visible(ready, links, victim_uavs):
            detect_s = now
        if healed_at is None:
            lost_seen = fault.kind == "agent_kill" and all(links.get(u) == "lost" for u in victim_uavs)
            if now >= fault.heal_after_s() or (lost_seen and now >= DOWN_S):
                fault.heal()
                healed_at, heal_ns = now, time.time_ns()
        elif ready and links and all(v == "active" for v in links.values()) and running >= missions_before:
            resume_s = now - healed_at
            break
        dep.sample_resources()
        time.sleep(POLL_S)
    ready, links, running = dep.view()
    row: dict[str, Any] = {
        "fault": fault.kind,
        "at_utc": datetime.fromtimestamp(t0_ns / 1e9, UTC).isoformat(timespec="seconds"),
        "t0_ns": t0_ns,
        "heal_ns": heal_ns,
        "detect_s": None if detect_s is None else round(detect_s, 2),
        "heal_s": None if healed_at is None else round(healed_at, 2),
        "resume_s": None if resume_s is None else round(resume_s, 2),
        "missions_running_before": missions_before,
        "missions_running_after": running,
        "links_before": {k: sum(1 for v in links_before.values() if v == k) for k in ("active", "stale", "lost")},
        "links_after": {k: sum(1 for v in links.values() if v == k) for k in ("active", "stale", "lost")},
        "most_stale": worst["stale"],
        "most_lost": worst["lost"],
        "writer_before": writer_before,
        "writer_queue_max": queue_max,
    }
    if fault.counters is not None:
        row["nft"] = {**fault.counters, "ratio": round(fault.counters["dropped"] / max(1, fault.counters["seen"]), 4)}
    return row


def soak(args: argparse.Namespace) -> dict[str, Any]:
    import zenoh  # noqa: F401  (fail early without the project installed)
    from sqlalchemy import create_engine

    from protocol.mission import MissionSpec
    from protocol.zenoh_config import free_loopback_port
    from tests.resilience.conftest import PgCluster, pg_bindir

    bindir = pg_bindir()
    if bindir is None:
        raise RuntimeError("initdb/pg_ctl not found (SKYRING_PG_BINDIR, /usr/lib/postgresql/*/bin, PATH)")
    specs = fleet_specs(args.uavs, args.per_mission)
    for s in specs:
        MissionSpec.model_validate(s)
    faults: list[str] = args.faults
    pg_root = Path(tempfile.mkdtemp(prefix="skyring-soak-pg-"))
    run_as = "postgres" if os.geteuid() == 0 else None
    pg = PgCluster(bindir, pg_root, free_loopback_port(), run_as=run_as)
    with tempfile.TemporaryDirectory(prefix="skyring-soak-") as tmp:
        dep = Deployment(Path(tmp), pg, args.hosts, netns=args.netns, bus_auth=not args.insecure_bus)
        try:
            if run_as is not None:
                shutil.chown(pg_root, run_as)
            pg.init()
            pg.start()
            if dep.netns:
                dep.make_namespaces()
            place_specs(dep, specs)
            dep.issue_bus()
            dep.start_router()
            time.sleep(1.0)
            dep.start_server()
            ready_s = dep.wait_ready()
            for host in dep.host_ids:
                dep.start_host(host)
            want = {u["id"] for s in specs for u in s["uavs"]}
            t = time.monotonic()
            while time.monotonic() - t < 300:
                _, links, _ = dep.view()
                if want <= {u for u, v in links.items() if v == "active"}:
                    break
                time.sleep(1.0)
            else:
                raise RuntimeError("agents not all active within 300 s")
            t = time.monotonic()
            for s in specs:
                mid = dep.api("POST", "/api/v1/missions", s)["id"]
                dep.start_mission(mid)
            start_s = time.monotonic() - t
            log(f"{args.uavs} UAVs in {len(specs)} missions started in {start_s:.1f} s")
            victim_uavs = {u["id"] for s in specs for i, u in enumerate(s["uavs"]) if i % args.hosts == args.hosts - 1}
            engine = create_engine(pg.url, pool_pre_ping=True)
            dep.sample_resources()
            results = []
            t_soak, t_soak_ns = time.monotonic(), time.time_ns()
            k = 0
            while time.monotonic() - t_soak < args.minutes * 60.0 and faults:
                slot_end = t_soak + (k + 1) * args.fault_every_s
                _, _, running = dep.view()
                fault = Fault(faults[k % len(faults)], dep)
                log(f"fault {k + 1}: {fault.kind}")
                row = run_fault(dep, fault, victim_uavs, running)
                while time.monotonic() < min(slot_end, t_soak + args.minutes * 60.0):
                    dep.sample_resources()
                    time.sleep(1.0)
                until_ns = time.time_ns()
                with contextlib.suppress(Exception):  # the store may still be catching up: counted below
                    row["lost_by_seq"] = seq_gaps(engine, row["t0_ns"], until_ns)
                with contextlib.suppress(Exception):
                    row["events"] = link_events(engine, row["t0_ns"], until_ns, victim_uavs)
                row["writer_dropped"] = writer_dropped(row.pop("writer_before"), dep.writer_counters())
                if fault.kind in NET_FAULTS:
                    with contextlib.suppress(Exception):
                        row["victim_window"] = victim_window(engine, victim_uavs, row["t0_ns"], row["heal_ns"])
                log(json.dumps(row))
                results.append(row)
                k += 1
            soak_end_ns = time.time_ns()  # before the hosts stop: their UAVs' losses then are not the soak's
            published: dict[str, int | None] = {}
            for host in dep.host_ids:
                dep.procs.stop(host)
                published[host] = _final_published(dep.procs.log_tail(host, 20000))
            time.sleep(3.0)  # the writer's last batches
            return {
                "uavs": args.uavs,
                "hosts": args.hosts,
                "bus_auth": dep.bus_auth,
                "missions": len(specs),
                "minutes": args.minutes,
                "server_ready_s": round(ready_s, 2),
                "mission_start_s": round(start_s, 1),
                "faults": results,
                "published_last_processes": sum(require_counts("published", published).values()),
                "stored_rows": stored_rows(engine),
                "lost_by_seq_total": seq_gaps(engine, 60_000_000_000, 2**63 - 1),
                "missions_aborted": link_events(engine, t_soak_ns, soak_end_ns, victim_uavs)["mission.aborted"],
                "netns": {h: {"name": n.name, "ns_ip": n.ns_ip, "router_ip": n.root_ip} for h, n in dep.net.items()},
                "processes": {
                    n: {"start": dep.first[n], "max": dep.peak[n], "end": dep.last.get(n)} for n in sorted(dep.first)
                },
            }
        except Exception as e:
            raise RuntimeError(f"{e}\n--- server log ---\n{dep.procs.log_tail('server', 4000)}") from e
        finally:
            dep.procs.stop_all()
            dep.remove_namespaces()
            with contextlib.suppress(Exception):
                if pg.data.is_dir() and pg.running():
                    pg.stop("immediate")
            shutil.rmtree(pg_root, ignore_errors=True)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The flags, checked: ``faults`` becomes the list of fault names and ``netns`` whether the run
    needs namespaces (a network fault among them). Exits 2 with one line on a bad flag, or when a
    network fault is asked for and this machine cannot make namespaces (the reason)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="soak length (0.5-60 min)")
    ap.add_argument("--fault-every-s", type=float, default=60.0, help="seconds between faults (>= 30)")
    ap.add_argument("--uavs", type=int, default=1000, help="vehicles (>= hosts)")
    ap.add_argument("--hosts", type=int, default=2, help="agent host processes (2-8)")
    ap.add_argument("--per-mission", type=int, default=200, help="UAVs per mission at most")
    ap.add_argument("--insecure-bus", action="store_true", help="an unauthenticated bus (module docstring)")
    ap.add_argument(
        "--faults",
        default=",".join(FAULTS),
        help=f"comma-separated, in turn: {', '.join(FAULTS)} ({', '.join(NET_FAULTS)}: root and ip netns)",
    )
    args = ap.parse_args(argv)
    if not 0.5 <= args.minutes <= 60:
        ap.error("--minutes must be in [0.5, 60]")
    if args.fault_every_s < 30:
        ap.error("--fault-every-s must be >= 30 (a fault needs time to be detected and undone)")
    if not 2 <= args.hosts <= 8 or args.uavs < args.hosts:
        ap.error("--hosts must be in [2, 8] and --uavs >= --hosts (a killed host leaves survivors)")
    faults = [f.strip() for f in args.faults.split(",") if f.strip()]
    bad = [f for f in faults if f not in FAULTS]
    if bad:
        ap.error(f"unknown fault(s) {', '.join(bad)}; choose from {', '.join(FAULTS)}")
    if not faults:
        ap.error(f"--faults names no fault; choose from {', '.join(FAULTS)}")
    args.faults = faults
    args.netns = any(f in NET_FAULTS for f in faults)
    if args.netns and (why := netns_unavailable()) is not None:
        net = ", ".join(f for f in NET_FAULTS if f in faults)
        ap.exit(2, f"{ap.prog}: --faults {net} needs network namespaces, unavailable here: {why}\n")
    return args


def _exit_on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM as an exit, so that the soak's cleanup (processes, PostgreSQL, namespaces) runs."""
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    before = calibration()
    out: dict[str, Any] = {"date": datetime.now(UTC).isoformat(timespec="seconds"), "cpus": os.cpu_count()}
    out.update(soak(args))
    out["calibration"] = {"before": before, "after": calibration()}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
