"""Fixtures of the deployment tests (tests/deploy)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh


@pytest.fixture
def sessions() -> Iterator[list[zenoh.Session]]:
    """Zenoh sessions a test opens (append them): closed at its end, whatever happened."""
    opened: list[zenoh.Session] = []
    yield opened
    for s in opened:
        s.close()  # type: ignore[no-untyped-call]
