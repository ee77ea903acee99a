"""No secret in a log line (server.logredact, issue 14): what the filter rewrites and what it keeps."""

from __future__ import annotations

import io
import logging

import pytest

from server import logredact
from server.logredact import REDACTED, redact

TOKEN = "skr_0123456789abcdef_" + "A" * 43


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        (
            '127.0.0.1:5 - "GET /api/v1/ws?token=s3cret-admin-token&x=1 HTTP/1.1" 101',
            f'127.0.0.1:5 - "GET /api/v1/ws?token={REDACTED}&x=1 HTTP/1.1" 101',
        ),
        ('"WebSocket /ws?ticket=skt_abc-DEF_9" [accepted]', f'"WebSocket /ws?ticket={REDACTED}" [accepted]'),
        ("/x?a=1&TOKEN=abc", f"/x?a=1&TOKEN={REDACTED}"),
        ("Authorization: Bearer s3cret", f"Authorization: Bearer {REDACTED}"),
        ("protocols: skyring.v1, bearer.s3cret", f"protocols: skyring.v1, bearer.{REDACTED}"),
        (f"leaked {TOKEN} here", f"leaked skr_0123456789abcdef_{REDACTED} here"),
        ("GET /api/v1/missions?limit=5 200", "GET /api/v1/missions?limit=5 200"),
        ("created admin token 0123456789abcdef", "created admin token 0123456789abcdef"),
    ],
)
def test_redact(line: str, expected: str) -> None:
    assert redact(line) == expected
    assert redact(expected) == expected  # idempotent


def test_installed_filter_rewrites_records_of_every_logger_through_the_handler() -> None:
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    access = logging.getLogger("uvicorn.access")
    old_handlers, old_propagate = access.handlers[:], access.propagate
    access.handlers, access.propagate = [handler], False
    try:
        assert logredact.install(("uvicorn.access",)) == 1
        assert logredact.install(("uvicorn.access",)) == 0  # idempotent
        access.warning('%s - "%s %s HTTP/%s" %d', "127.0.0.1:1", "GET", "/api/v1/ws?token=hunter2-secret", "1.1", 101)
        logging.getLogger("uvicorn.access.child").warning("Bearer %s", "hunter2-secret")  # propagated
    finally:
        access.handlers, access.propagate = old_handlers, old_propagate
    text = stream.getvalue()
    assert "hunter2" not in text
    assert text.splitlines() == [
        f'127.0.0.1:1 - "GET /api/v1/ws?token={REDACTED} HTTP/1.1" 101',
        f"Bearer {REDACTED}",
    ]
