"""A fixed one-way delay between an agent-host namespace and the router (issue 13, item 5: "50 ms
delay"), made with ``tc netem`` where the kernel has it, else with a userspace TUN relay.

:class:`TunDelayLine` (this kernel has no netem): two TUN devices, one in the root namespace and
one in the agent host's (:class:`tests.resilience.netns.NetHost`), joined by a thread of this
process (at niceness -10, so a loaded machine holds packets no longer than it must): every IPv4
packet the kernel sends into one is read, held ``delay_s`` in a priority queue ordered by due
time (arrival + ``delay_s``, so the order of each direction is kept), and written into the
other, where the kernel receives it as if it came off a wire. Starting it routes the two link
addresses over it (a ``/32`` route each side, more specific than the veth's ``/30``, same source
addresses, so established TCP connections move onto it and back); stopping it deletes those
routes, passes on what it still holds when it is due, and closes the devices
(a TUN device lives as long as its file descriptor). The queue is bounded
(``queue_limit`` packets; more are dropped and counted). A round trip through it therefore
gains ``2 * delay_s``; :attr:`TunDelayLine.lateness_s` records how late each packet left (its
write time minus its due time), so a relay starved of CPU shows in the figures.

:class:`NetemDelay`: ``tc qdisc ... netem delay`` on both ends of the veth.
:func:`delay_line` picks one.

Linux TUN API used: ``open("/dev/net/tun")``, ``ioctl(TUNSETIFF, struct ifreq{name, IFF_TUN |
IFF_NO_PI})``, then ``read``/``write`` of whole IP packets; ``ip link set DEV netns NAME`` moves
the namespace side (its descriptor keeps working).
"""

from __future__ import annotations

import contextlib
import fcntl
import heapq
import os
import select
import shutil
import struct
import threading
import time
from typing import Protocol

from tests.resilience.netns import NetHost, run

TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
MAX_PACKET = 65535
LATENESS_KEPT = 100_000
"""Lateness samples kept (the first ones): a bounded record."""


class DelayLine(Protocol):
    """A one-way delay each way between a namespace and the root namespace."""

    mechanism: str
    delay_s: float

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def figures(self) -> dict[str, object]: ...


def _open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    try:
        fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    except OSError:
        os.close(fd)
        raise
    return fd


class TunDelayLine:
    """The userspace relay of the module docstring, holding each packet ``delay_s`` (s)."""

    mechanism = "tun relay"

    def __init__(self, host: NetHost, delay_s: float, *, queue_limit: int = 20_000) -> None:
        if not 0.0 < delay_s < 10.0:
            raise ValueError(f"delay_s must be in (0, 10) s, got {delay_s}")
        self.host = host
        self.delay_s = delay_s
        self.queue_limit = queue_limit
        base = host.root_if[:-1]
        self.root_tun, self.ns_tun = f"{base}t", f"{base}u"
        self.relayed = {"to_router": 0, "to_host": 0}
        self.dropped_full = 0
        self.write_errors = 0
        self.max_queued = 0
        self.lateness_s: list[float] = []
        self._fds: list[int] = []
        self._routes: list[list[str]] = []
        self._stopping = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Make the devices, start the relay, then route the link over it."""
        h = self.host
        try:
            root_fd = _open_tun(self.root_tun)
            self._fds.append(root_fd)
            ns_fd = _open_tun(self.ns_tun)
            self._fds.append(ns_fd)
            run(["ip", "link", "set", self.ns_tun, "netns", h.name])
            run(["ip", "link", "set", self.root_tun, "up"])
            h.exec(["ip", "link", "set", self.ns_tun, "up"])
            self._thread = threading.Thread(
                target=self._relay, args=(root_fd, ns_fd), name=f"delay-{h.name}", daemon=True
            )
            self._thread.start()
            self._route(["ip", "route", "add", f"{h.ns_ip}/32", "dev", self.root_tun, "src", h.root_ip])
            self._route([*h.wrap, "ip", "route", "add", f"{h.root_ip}/32", "dev", self.ns_tun, "src", h.ns_ip])
        except BaseException:
            self.stop()
            raise

    def _route(self, add: list[str]) -> None:
        run(add)
        self._routes.append([*add[: add.index("add")], "del", *add[add.index("add") + 1 :]])

    def stop(self) -> None:
        """Route the link back onto the veth, pass on what is held, close the devices (once)."""
        if self._stopping.is_set():
            return
        for delete in reversed(self._routes):
            with contextlib.suppress(RuntimeError):
                run(delete)
        self._routes.clear()
        self._stopping.set()
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(self.delay_s + 5.0)
            self._thread = None
        for fd in [*self._fds, self._wake_r, self._wake_w]:
            os.close(fd)
        self._fds.clear()

    def _relay(self, root_fd: int, ns_fd: int) -> None:
        # a loaded machine should delay the packets as little as it can: this thread (Linux
        # niceness is per thread) runs ahead of ordinary work; root may raise it, others keep 0
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -10)
        held: list[tuple[float, int, int, bytes]] = []  # (due monotonic s, arrival no., out fd, packet)
        out_of = {root_fd: ns_fd, ns_fd: root_fd}
        way = {root_fd: "to_host", ns_fd: "to_router"}
        arrivals = 0
        while not (self._stopping.is_set() and not held):
            now = time.monotonic()
            while held and held[0][0] <= now:
                due, _, out, packet = heapq.heappop(held)
                try:
                    os.write(out, packet)
                except OSError:
                    self.write_errors += 1
                if len(self.lateness_s) < LATENESS_KEPT:
                    self.lateness_s.append(time.monotonic() - due)
            wait_s = min(0.5, held[0][0] - now) if held else 0.5
            ready, _, _ = select.select([root_fd, ns_fd, self._wake_r], [], [], max(0.0, wait_s))
            now = time.monotonic()
            for fd in ready:
                if fd == self._wake_r:
                    os.read(fd, 64)
                    continue
                while True:
                    try:
                        packet = os.read(fd, MAX_PACKET)
                    except (BlockingIOError, OSError):
                        break
                    if not packet or packet[0] >> 4 != 4:  # IPv4 only: the link carries nothing else
                        continue
                    if len(held) >= self.queue_limit:
                        self.dropped_full += 1
                        continue
                    heapq.heappush(held, (now + self.delay_s, arrivals, out_of[fd], packet))
                    arrivals += 1
                    self.relayed[way[fd]] += 1
            self.max_queued = max(self.max_queued, len(held))

    def figures(self) -> dict[str, object]:
        """What it relayed and how late (ms) packets left it."""
        late = sorted(self.lateness_s)

        def pct(q: float) -> float | None:
            return round(1000 * late[min(len(late) - 1, int(q * len(late)))], 2) if late else None

        return {
            "mechanism": self.mechanism,
            "delay_ms": round(1000 * self.delay_s, 1),
            "relayed": dict(self.relayed),
            "dropped_queue_full": self.dropped_full,
            "write_errors": self.write_errors,
            "max_queued": self.max_queued,
            "late_ms_p50": pct(0.5),
            "late_ms_p99": pct(0.99),
            "late_ms_max": pct(1.0),
        }


class NetemDelay:
    """``tc qdisc add dev VETH root netem delay`` on both ends of the veth."""

    mechanism = "tc netem"

    def __init__(self, host: NetHost, delay_s: float) -> None:
        self.host = host
        self.delay_s = delay_s
        self._on: list[list[str]] = []

    def start(self) -> None:
        ms = f"{1000 * self.delay_s:g}ms"
        for wrap, dev in (([], self.host.root_if), (self.host.wrap, self.host.ns_if)):
            run([*wrap, "tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", ms])
            self._on.append([*wrap, "tc", "qdisc", "del", "dev", dev, "root"])

    def stop(self) -> None:
        for delete in self._on:
            with contextlib.suppress(RuntimeError):
                run(delete)
        self._on.clear()

    def figures(self) -> dict[str, object]:
        return {"mechanism": self.mechanism, "delay_ms": round(1000 * self.delay_s, 1)}


def netem_available(host: NetHost) -> bool:
    """Whether ``tc netem`` works on ``host``'s veth (tried and removed at once)."""
    if shutil.which("tc") is None:
        return False
    probe = NetemDelay(host, 0.001)
    try:
        probe.start()
    except RuntimeError:
        return False
    finally:
        probe.stop()
    return True


def delay_line(host: NetHost, delay_s: float) -> DelayLine:
    """netem where the kernel has it (the issue's first choice), else the TUN relay; not started."""
    if netem_available(host):
        return NetemDelay(host, delay_s)
    return TunDelayLine(host, delay_s)
