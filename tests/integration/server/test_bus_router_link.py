"""ZenohBus as a client of a separate router process (server.bus.router_link, issue 13).

A real ``skyring router`` on a free loopback port, a peer of the test holding two UAV liveliness
tokens (as an agent host does), and the station's bus on a client session with
``router_required=True``. Killing the router (SIGKILL) deletes every token the client learnt
through it: none of those DELETEs may reach the bus's liveliness callbacks (whether the client saw
the router gone in that callback or only at its next poll). When the router returns, the tokens
are re-read and reported alive; a DELETE while linked is a loss as before, reported by the poll
that follows its hold time.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator

import pytest
import zenoh

from protocol import Keys
from protocol.zenoh_config import build_config, free_loopback_port
from server.bus.zenoh_bus import ZenohBus
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(60)


class Router:
    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        argv = [sys.executable, "-m", "skyring.cli", "router", "--listen", self.endpoint]
        self.proc = subprocess.Popen(argv, stderr=subprocess.DEVNULL)
        port = int(self.endpoint.rsplit(":", 1)[1])

        def accepting() -> bool:
            with socket.socket() as s:
                s.settimeout(0.5)
                return s.connect_ex(("127.0.0.1", port)) == 0

        assert wait_until(accepting, 30), "the router never listened"

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)


@pytest.fixture
def router() -> Iterator[Router]:
    r = Router()
    r.start()
    try:
        yield r
    finally:
        r.stop()


def test_deletes_without_a_router_are_no_news_and_the_tokens_are_re_read_when_it_returns(router: Router) -> None:
    keys = Keys("skyring")
    client = zenoh.open(build_config(mode="client", connect=[router.endpoint]))
    peer = zenoh.open(build_config(mode="peer", connect=[router.endpoint]))
    seen: list[tuple[str, bool]] = []
    lock = threading.Lock()

    def on_alive(uav_id: str, alive: bool) -> None:
        with lock:
            seen.append((uav_id, alive))

    def changes() -> list[tuple[str, bool]]:
        with lock:
            return list(seen)

    tokens = {u: peer.liveliness().declare_token(keys.alive_uav(u)) for u in ("uav-1", "uav-2")}
    bus = ZenohBus(client, keys, router_required=True)
    try:
        reg = bus.on_liveliness(on_alive)
        assert wait_until(lambda: bus.alive() == {"uav-1", "uav-2"}, 15), bus.alive()
        assert wait_until(lambda: bus.poll_router().hearing, 5)
        seen.clear()

        router.kill()
        assert wait_until(lambda: not bus.poll_router().linked, 5)
        link = bus.router_link
        assert link.losses == 1 and not link.hearing and bus.router_deaf_since_mono_s is not None
        assert wait_until(lambda: bus.poll_router().unheeded_deletes == 2, 5), (bus.router_link, changes(), bus.alive())
        assert changes() == []  # the router went, not the UAVs
        assert bus.alive() == {"uav-1", "uav-2"}
        tokens.pop("uav-2").undeclare()  # a UAV that really goes while the station hears nothing

        router.start()
        assert wait_until(lambda: bus.poll_router().linked, 20), "the client never rejoined the router"
        assert wait_until(lambda: ("uav-1", True) in changes(), 10), changes()
        assert ("uav-2", False) not in changes()  # judged by its silence, not by a missing reply
        assert bus.router_link.losses == 1
        assert wait_until(lambda: bus.poll_router().hearing, 5)
        assert bus.resync() == {"uav-1"}, (list(client.liveliness().get(keys.all_alive_uavs, timeout=2)), changes())

        seen.clear()
        tokens.pop("uav-1").undeclare()  # linked again: a DELETE is news
        assert wait_until(lambda: (bus.poll_router(), changes())[1] == [("uav-1", False)], 10), changes()
        assert bus.alive() == {"uav-2"}  # its deletion was never heard; the registry judges its silence
        reg.cancel()
    finally:
        for t in tokens.values():
            t.undeclare()
        bus.close()
        peer.close()  # type: ignore[no-untyped-call]
        client.close()  # type: ignore[no-untyped-call]


def test_a_bus_that_needs_no_router_reports_its_link_always_ok() -> None:
    session = zenoh.open(build_config(mode="peer", listen=["tcp/127.0.0.1:0"]))
    try:
        with ZenohBus(session, Keys("skyring")) as bus:
            link = bus.poll_router()
            assert (link.required, link.linked, link.hearing) == (False, True, True)
            assert bus.router_deaf_since_mono_s is None and link.check(0.0) == "ok"
    finally:
        session.close()  # type: ignore[no-untyped-call]
