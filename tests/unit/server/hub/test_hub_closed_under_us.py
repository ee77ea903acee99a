"""A connection the ASGI server closed under the hub (uvicorn's keepalive ping timeout: close 1011,
then every send refused with a RuntimeError) ends as a client gone: no error logged, nothing more sent
or closed, the client forgotten (server.hub.client.closed_under_us). Seen live by
tests/resilience/test_ws_abuse.py (``ws client 2: ws-2-sender failed`` with a traceback)."""

from __future__ import annotations

import asyncio
import logging

import pytest

from server.hub.client import closed_under_us
from server.hub.fanout import Hub
from tests.unit.server.hub.test_hub import FakeSocket, _connect, _run, _until

UVICORN = "Unexpected ASGI message 'websocket.send', after sending 'websocket.close'."


class ClosedUnderUs(FakeSocket):
    """Sends work until :attr:`closed_by_server`; then every send and close raises as uvicorn's do."""

    def __init__(self) -> None:
        super().__init__()
        self.closed_by_server = False
        self.close_calls = 0

    async def send_text(self, data: str) -> None:
        if self.closed_by_server:
            raise RuntimeError(UVICORN)
        await super().send_text(data)

    async def close(self, code: int = 1000, reason: str | None = None) -> None:
        self.close_calls += 1
        raise RuntimeError(UVICORN.replace("websocket.send", "websocket.close"))


def test_closed_under_us_knows_the_servers_words_only() -> None:
    assert closed_under_us(RuntimeError(UVICORN))
    assert closed_under_us(RuntimeError('Cannot call "send" once a close message has been sent.'))
    assert not closed_under_us(RuntimeError("something else broke"))


def test_a_connection_closed_by_the_server_ends_quietly(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="skyring.server.hub")

    async def main() -> None:
        hub = Hub(version="t")
        sock = ClosedUnderUs()
        task = await _connect(hub, sock)
        sock.send({"op": "subscribe", "mission_id": "m-1", "channels": ["events"]})
        await _until(lambda: sock.ops() == ["server_info", "subscribed"])
        sock.closed_by_server = True  # the keepalive timed out
        hub.publish_event("m-1", {"n": 1})
        await asyncio.wait_for(task, 3.0)  # the sender's refused send ends the connection
        assert hub.stats()["clients"] == 0 and hub.subscribers("m-1") == 0
        assert sock.close_calls == 0  # no close frame on a connection the server closed

    _run(main)
    records = [r for r in caplog.records if r.name == "skyring.server.hub"]
    assert not [r for r in records if r.levelno >= logging.WARNING], [r.getMessage() for r in records]
    assert records[-1].getMessage() == "ws client 1 (tester) gone (close code 1011)"


def test_another_runtime_error_is_still_the_hubs_failure(caplog: pytest.LogCaptureFixture) -> None:
    class Broken(FakeSocket):
        async def send_text(self, data: str) -> None:
            raise RuntimeError("something else broke")

    async def main() -> None:
        hub = Hub(version="t")
        await asyncio.wait_for(hub.serve(Broken(), "x"), 3.0)
        assert hub.stats()["clients"] == 0

    _run(main)
    assert any("ws-1-sender failed" in r.getMessage() for r in caplog.records if r.levelno == logging.ERROR)
