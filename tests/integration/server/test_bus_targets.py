"""The ZenohBus's target-state subscription over real Zenoh: good states delivered, bad ones counted."""

from __future__ import annotations

import time

import pytest
import zenoh

from protocol import ENCODING, Keys, TargetState, encode
from protocol.zenoh_config import build_config, free_loopback_port, has_match, open_router
from server.bus.zenoh_bus import ZenohBus
from server.live.targets import TargetTracks
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(60)


def test_target_states_reach_the_callbacks_and_bad_payloads_are_counted() -> None:
    port = free_loopback_port()
    with open_router(port) as router, ZenohBus(router, Keys()) as bus:
        tracks = TargetTracks()
        got: list[tuple[str, int]] = []
        bus.on_target_state(tracks.note)
        bus.on_target_state(lambda s: got.append((s.target_id, s.seq)))
        peer = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            pubs = {t: peer.declare_publisher(f"skyring/target/{t}/state", encoding=ENCODING) for t in ("t-1", "t-2")}
            assert wait_until(lambda: all(has_match(p) for p in pubs.values()), 5.0)
            good = TargetState(target_id="t-1", seq=7, t_s=1.5, stamp_ns=1, x_m=7.5, y_m=-2.0, vx_mps=5.0, vy_mps=0.0)
            for key, payload in [
                ("t-1", b"{not json"),
                ("t-2", encode(good)),  # a valid state on another target's key
                ("t-1", encode(good)),
            ]:
                pubs[key].put(payload)
                time.sleep(0.1)
            delivered = wait_until(lambda: got == [("t-1", 7)] and bus.malformed.total == 2, 5.0)
            assert delivered, (got, bus.malformed.counts())
            assert bus.malformed.count("skyring/target/t-2/state") == 1
            held = tracks.newest("t-1")
            assert held is not None and (held.x_m, held.y_m) == (7.5, -2.0)
        finally:
            peer.close()  # type: ignore[no-untyped-call]
