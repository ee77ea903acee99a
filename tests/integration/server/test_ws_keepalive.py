"""A client that stops reading is closed by the server's WebSocket keepalive (uvicorn: a ping every
``ws_ping_interval`` s, the connection failed with 1011 when no pong came within ``ws_ping_timeout``
s), and the hub takes that as the client gone — not as its own failure — and forgets it (docs/api.md,
WebSocket). Found by tests/resilience/test_ws_abuse.py: uvicorn refuses every send after its
keepalive close with ``RuntimeError("Unexpected ASGI message 'websocket.send', after sending
'websocket.close'.")``, which the hub's sender logged as ``ws client N: ws-N-sender failed`` with a
traceback."""

from __future__ import annotations

import json
import logging
import os
import threading
import time

import pytest

from tests.integration.server.test_ws import GOOD, live_server
from tests.resilience.ws_clients import RawClient

pytestmark = pytest.mark.timeout(60)


def test_keepalive_closes_a_client_that_stopped_reading_without_a_hub_error(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="skyring.server.hub")
    pad = os.urandom(2_000).hex()  # 4 kB events, a few hundred a second: the stuck socket fills at once
    options = {"ws_ping_interval": 0.5, "ws_ping_timeout": 0.5}
    with live_server(uvicorn_options=options, queue_size=4) as live:
        stuck = RawClient(live.port, token=GOOD, rcvbuf=4096)
        stop = threading.Event()

        def publish() -> None:
            n = 0
            while not stop.wait(0.003):
                live.hub.publish_event("m-1", {"n": n, "pad": pad})
                n += 1

        producer = threading.Thread(target=publish, daemon=True)
        try:
            stuck.send_text(json.dumps({"op": "subscribe", "mission_id": "m-1", "channels": ["events"]}))
            assert_until(lambda: live.hub.subscribers("m-1") == 1, 10.0)
            producer.start()
            assert_until(lambda: live.hub.stats()["clients"] == 0, 20.0)  # closed by the keepalive, forgotten
            time.sleep(0.5)  # events published after the close: nothing is sent, nothing fails
        finally:
            stop.set()
            producer.join(timeout=5)
            stuck.close()
    messages = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "skyring.server.hub"]
    assert not [m for level, m in messages if level >= logging.WARNING], messages
    assert any(" gone (close code " in m for _, m in messages), messages


def assert_until(cond: object, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise AssertionError("condition not met in time")
