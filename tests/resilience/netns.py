"""Agent hosts in network namespaces of their own, and faults made between them and the router
(issue 13, resilience item 5; the deployment section: "agent hosts in their own network
namespaces, so traffic really crosses an interface").

:class:`NetHost`: one namespace ``sky-<pid>-<tag>`` joined to the root namespace by a veth pair
with a private /30 of ``10.213.0.0/16`` (the root side, where ``skyring router`` listens, is
``.1``, the namespace side ``.2``); the namespace has its loopback up and nothing else, so a
process started in it (:attr:`NetHost.wrap`: ``ip netns exec NAME``) reaches only the root side
address. A Zenoh peer in it listens on the namespace's own loopback (the default,
``protocol.zenoh_config.LOOPBACK_PEER_LISTEN``): the locator the router gossips about it is
reachable from no other namespace, so its only link is the one to the router, and a fault on
that link is a fault between the agent host and the router (:meth:`NetHost.links`).

Faults are one nft table ``inet skyring_fault`` inside the namespace, on its input and output
hooks, matching the traffic to and from the router's address (so it holds whichever interface
carries it, the veth or a delay line of :mod:`tests.resilience.delayline`): :meth:`NetHost.lose`
drops ``percent`` % of TCP packets each way (``numgen random mod 100 < percent``),
:meth:`NetHost.partition` drops them all, :meth:`NetHost.heal` deletes the table; each rule
counts what it saw and dropped (:meth:`NetHost.fault_counters`). Everything lives in the
namespace (its veth end, its tables) or dies with the test process (the delay line's TUN
devices), so :meth:`NetHost.delete` (``ip netns del``, after killing what still runs in it)
leaves nothing behind.

:func:`require_netns` skips a test that cannot make namespaces (not root, no ``ip``/``nft``/``ss``/
``/dev/net/tun``), or fails it when ``SKYRING_REQUIRE_NETNS=1`` (CI, .ci/run).
:func:`tcp_rtts_s` measures round trips from a namespace to the router's address, the self-check
that a fault is what it says before the system's figures are read.
"""

from __future__ import annotations

import ipaddress
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import NoReturn

import pytest

ADDRESS_BLOCK = ipaddress.IPv4Network("10.213.0.0/16")
"""The only addresses the namespaces use: a /30 each, chosen free of the root namespace's routes."""
FAULT_TABLE = "skyring_fault"
REQUIRE_ENV = "SKYRING_REQUIRE_NETNS"


def netns_unavailable() -> str | None:
    """Why this machine cannot run the namespace tests, or None."""
    if os.geteuid() != 0:
        return "not root (network namespaces, veth and nft need CAP_NET_ADMIN)"
    for tool in ("ip", "nft", "ss"):
        if shutil.which(tool) is None:
            return f"no {tool!r} on PATH"
    if not os.access("/dev/net/tun", os.R_OK | os.W_OK):
        return "no /dev/net/tun (the delay line's TUN devices)"
    return None


def _unavailable(reason: str) -> NoReturn:
    if os.environ.get(REQUIRE_ENV) == "1":
        pytest.fail(f"{REQUIRE_ENV}=1 but network namespaces cannot be made here: {reason}")
    pytest.skip(f"no network namespaces ({reason}); set {REQUIRE_ENV}=1 to fail instead")


def require_netns() -> None:
    """Skip (or fail, ``SKYRING_REQUIRE_NETNS=1``) unless namespaces can be made here."""
    if (reason := netns_unavailable()) is not None:
        _unavailable(reason)


def run(cmd: list[str], *, stdin: str | None = None, timeout_s: float = 15.0) -> str:
    """Run ``cmd``; its stdout, or RuntimeError with its output when it fails."""
    done = subprocess.run(cmd, input=stdin, capture_output=True, text=True, timeout=timeout_s, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}): {done.stdout}{done.stderr}")
    return done.stdout


def _free_subnet(taken: set[ipaddress.IPv4Network], start: int) -> ipaddress.IPv4Network:
    subnets = list(ADDRESS_BLOCK.subnets(new_prefix=30))
    for i in range(len(subnets)):
        net = subnets[(start + i) % len(subnets)]
        if not any(net.overlaps(t) for t in taken):
            return net
    raise RuntimeError(f"no free /30 left in {ADDRESS_BLOCK}")


def _root_routes() -> set[ipaddress.IPv4Network]:
    out: set[ipaddress.IPv4Network] = set()
    for r in json.loads(run(["ip", "-j", "-4", "route", "show", "table", "all"]) or "[]"):
        dst = r.get("dst", "")
        if dst and dst != "default":
            with suppress(ValueError):
                out.add(ipaddress.IPv4Network(dst, strict=False))
    return out


@dataclass(frozen=True)
class NetHost:
    """One agent-host namespace and its veth link to the root namespace (module docstring)."""

    name: str
    """The namespace, ``sky-<pid>-<tag>``."""
    root_if: str
    ns_if: str
    root_ip: str
    """The router's side of the link (root namespace)."""
    ns_ip: str

    @property
    def wrap(self) -> list[str]:
        """The command prefix that runs a program inside the namespace."""
        return ["ip", "netns", "exec", self.name]

    def endpoint(self, port: int) -> str:
        """The Zenoh endpoint of a router listening on ``port`` of the link's root side."""
        return f"tcp/{self.root_ip}:{port}"

    def exec(self, cmd: list[str], *, stdin: str | None = None, timeout_s: float = 15.0) -> str:
        """Run ``cmd`` inside the namespace; its stdout (RuntimeError when it fails)."""
        return run([*self.wrap, *cmd], stdin=stdin, timeout_s=timeout_s)

    def _fault(self, out_rules: list[str], in_rules: list[str]) -> None:
        """Replace the fault table, atomically, with these rules on the output and input hooks."""
        chains = (
            f"  chain out {{ type filter hook output priority 0; policy accept; {'; '.join(out_rules)}; }}\n"
            f"  chain in {{ type filter hook input priority 0; policy accept; {'; '.join(in_rules)}; }}\n"
        )
        script = f"table inet {FAULT_TABLE}\ndelete table inet {FAULT_TABLE}\ntable inet {FAULT_TABLE} {{\n{chains}}}\n"
        self.exec(["nft", "-f", "-"], stdin=script)

    def lose(self, percent: int) -> None:
        """Drop ``percent`` % of the TCP packets to and from the router, each way at random."""
        if not 0 < percent < 100:
            raise ValueError(f"loss percent must be in 1..99, got {percent}")
        drop = f"meta l4proto tcp numgen random mod 100 < {percent} counter drop"
        self._fault(
            [f"ip daddr {self.root_ip} meta l4proto tcp counter", f"ip daddr {self.root_ip} {drop}"],
            [f"ip saddr {self.root_ip} meta l4proto tcp counter", f"ip saddr {self.root_ip} {drop}"],
        )

    def partition(self) -> None:
        """Drop every packet to and from the router."""
        self._fault(
            [f"ip daddr {self.root_ip} counter", f"ip daddr {self.root_ip} counter drop"],
            [f"ip saddr {self.root_ip} counter", f"ip saddr {self.root_ip} counter drop"],
        )

    def heal(self) -> None:
        """Remove every fault (the table; none is fine)."""
        self.exec(["nft", "-f", "-"], stdin=f"table inet {FAULT_TABLE}\ndelete table inet {FAULT_TABLE}\n")

    def fault_counters(self) -> dict[str, int]:
        """Packets the fault table saw and dropped, both ways summed: ``{"seen", "dropped"}``."""
        listing = json.loads(self.exec(["nft", "-j", "list", "table", "inet", FAULT_TABLE]))
        seen = dropped = 0
        for item in listing.get("nftables", []):
            rule = item.get("rule")
            if rule is None:
                continue
            exprs = rule.get("expr", [])
            packets = next((e["counter"]["packets"] for e in exprs if "counter" in e), 0)
            if any("drop" in e for e in exprs):
                dropped += packets
            else:
                seen += packets
        return {"seen": seen, "dropped": dropped}

    def links(self) -> list[tuple[str, int]]:
        """The (remote address, port) of every established TCP connection in the namespace."""
        out: list[tuple[str, int]] = []
        for line in self.exec(["ss", "-Htn", "state", "established"]).splitlines():
            parts = line.split()
            if len(parts) >= 4:  # Recv-Q Send-Q Local:Port Peer:Port
                host, _, port = parts[3].rpartition(":")
                out.append((host.strip("[]"), int(port)))
        return out

    def pids(self) -> list[int]:
        """Processes running inside the namespace."""
        try:
            return [int(p) for p in run(["ip", "netns", "pids", self.name]).split()]
        except RuntimeError:
            return []

    def kill_all(self, grace_s: float = 10.0) -> None:
        """Stop whatever still runs inside the namespace (processes this test started in it):
        SIGTERM, then SIGKILL after ``grace_s``."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pid in self.pids():
                with suppress(ProcessLookupError):
                    os.kill(pid, sig)
            end = time.monotonic() + grace_s
            while self.pids() and time.monotonic() < end:
                time.sleep(0.1)

    def delete(self) -> None:
        """Kill what runs in it and delete the namespace (its veth end, so the pair, and tables)."""
        self.kill_all()
        with suppress(RuntimeError):  # the pair at once (the namespace's end would go with it, later)
            run(["ip", "link", "del", self.root_if])
        with suppress(RuntimeError):
            run(["ip", "netns", "del", self.name])


def create_net_host(tag: str) -> NetHost:
    """A fresh namespace ``sky-<pid>-<tag>`` with its veth link up (module docstring)."""
    pid = os.getpid()
    name = f"sky-{pid}-{tag}"
    net = _free_subnet(_root_routes(), pid * 7 + sum(map(ord, tag)))
    root_ip, ns_ip = (str(a) for a in list(net.hosts())[:2])
    host = NetHost(name, f"sky{pid}{tag}r", f"sky{pid}{tag}n", root_ip, ns_ip)
    run(["ip", "netns", "add", name])
    try:
        run(["ip", "link", "add", host.root_if, "type", "veth", "peer", "name", host.ns_if])
        run(["ip", "link", "set", host.ns_if, "netns", name])
        run(["ip", "addr", "add", f"{root_ip}/30", "dev", host.root_if])
        run(["ip", "link", "set", host.root_if, "up"])
        host.exec(["ip", "link", "set", "lo", "up"])
        host.exec(["ip", "addr", "add", f"{ns_ip}/30", "dev", host.ns_if])
        host.exec(["ip", "link", "set", host.ns_if, "up"])
    except BaseException:
        host.delete()
        with suppress(RuntimeError):  # the root end, should the move into the namespace have failed
            run(["ip", "link", "del", host.root_if])
        raise
    return host


@contextmanager
def net_hosts(*tags: str) -> Iterator[dict[str, NetHost]]:
    """One :class:`NetHost` per tag, deleted on leaving even on failure (skips as :func:`require_netns`)."""
    require_netns()
    made: dict[str, NetHost] = {}
    try:
        for tag in tags:
            made[tag] = create_net_host(tag)
        yield made
    finally:
        for host in made.values():
            host.delete()


_RTT_CLIENT = """
import json, socket, sys, time
host, port, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
with socket.create_connection((host, port), timeout=10) as s:
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        s.sendall(b"x")
        if s.recv(1) != b"x":
            raise SystemExit("echo broke")
        out.append(time.perf_counter() - t0)
print(json.dumps(out))
"""


def tcp_rtts_s(host: NetHost, n: int = 20, *, timeout_s: float = 30.0) -> list[float]:
    """``n`` one-byte TCP round trips (s) from inside ``host``'s namespace to an echo server of
    this process on the router's address: the link as the agents' TCP sees it."""
    srv = socket.create_server((host.root_ip, 0))
    port = srv.getsockname()[1]
    srv.settimeout(timeout_s)

    def echo() -> None:
        with suppress(OSError), srv:
            conn, _ = srv.accept()
            with conn:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                while data := conn.recv(64):
                    conn.sendall(data)

    t = threading.Thread(target=echo, name="rtt-echo", daemon=True)
    t.start()
    try:
        out = host.exec([sys.executable, "-c", _RTT_CLIENT, host.root_ip, str(port), str(n)], timeout_s=timeout_s)
    finally:
        srv.close()
        t.join(5.0)
    rtts: list[float] = json.loads(out)
    return rtts
