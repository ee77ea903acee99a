"""Every write to the API is audited as an event: who, what, when, result (issue "Ground station", Auth).

:class:`AuditMiddleware` is a pure ASGI middleware: for each HTTP request whose method writes
(POST, PUT, PATCH, DELETE) it records, once the response has been sent, an event of type
``audit.<method>`` with ``actor`` the token's name (``anonymous`` when the request carried no
valid token), ``result`` ``ok`` (2xx) or ``<status> <code>`` (the error's code), and
``detail`` the method, path, route template, status, the caller's role and token id
(``actor_token_id``; names need not be unique), for errors the detail, and what the route
itself said the write was (:func:`note`: a command's ``op``, a new token's id, name and role —
never its secret). The mission concerned (path parameter ``mission_id``, or the ``id`` of a
mission just created) becomes the event's ``mission_id``, so a mission's events hold its audit
trail; ``GET /api/v1/audit`` lists them all. The principal is left in the request state by
:func:`server.api.auth.require` and :class:`server.api.gate.GateMiddleware` (which judges the
caller before the route reads the body, so refusals and 405s name their caller too).

Writes with no valid token cost an attacker nothing, so their rows are rate-limited
(:class:`AnonymousAuditLimit`): at most ``per_source`` rows per source address and ``total`` rows
from all sources per ``window_s``; the others are counted, not stored. The next stored row of an
unauthenticated write says how many were left out before it (``detail.suppressed_before``), and
``/metrics`` counts both (``skyring_audit_unauthenticated_writes_total``,
``skyring_audit_unauthenticated_suppressed_total``). Auth disabled, every caller is the anonymous
admin and every write is stored.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client.core import CounterMetricFamily
from prometheus_client.registry import Collector
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from protocol import validate_id

__all__ = ["AnonymousAuditLimit", "AuditMiddleware", "note"]

log = logging.getLogger("skyring.server.audit")

_WRITES = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_MAX_CAPTURE = 64 * 1024
_NOTE_KEY = "skyring_audit_note"


def note(request: Request, **what: Any) -> None:
    """Add JSON-ready facts about this write to its audit event (e.g. ``op="hold"``)."""
    noted: dict[str, Any] = request.scope.setdefault("state", {}).setdefault(_NOTE_KEY, {})
    noted.update(what)


class AnonymousAuditLimit(Collector):
    """How many audit rows of unauthenticated writes may be stored (module docstring); thread-safe.

    Windows are ``window_s`` long on ``clock`` (monotonic seconds, injectable for tests). At most
    ``max_sources`` addresses are tracked per window; writes from further ones count against
    ``total`` alone. Also a Prometheus collector of its two counters.
    """

    def __init__(
        self,
        *,
        per_source: int = 10,
        total: int = 100,
        window_s: float = 60.0,
        max_sources: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if per_source < 1 or total < per_source:
            raise ValueError(f"need 1 <= per_source <= total, not per_source={per_source}, total={total}")
        if not window_s > 0 or max_sources < 1:
            raise ValueError(f"need window_s > 0 and max_sources >= 1, not {window_s}, {max_sources}")
        self.per_source = per_source
        self.total = total
        self.window_s = window_s
        self.max_sources = max_sources
        self._clock = clock
        self._lock = threading.Lock()
        self._window = -1
        self._rows = 0
        self._by_source: dict[str, int] = {}
        self._pending = 0
        self.writes = 0
        """Unauthenticated writes seen."""
        self.suppressed = 0
        """Of those, writes whose audit row was not stored."""

    def admit(self, source: str) -> int | None:
        """None if this write's row is not to be stored; else how many rows were left out before it."""
        with self._lock:
            self.writes += 1
            window = int(self._clock() // self.window_s)
            if window != self._window:
                self._window, self._rows = window, 0
                self._by_source.clear()
            seen = self._by_source.get(source)
            if seen is None and len(self._by_source) < self.max_sources:
                seen = self._by_source[source] = 0
            if self._rows >= self.total or (seen is not None and seen >= self.per_source):
                self.suppressed += 1
                self._pending += 1
                return None
            if seen is not None:
                self._by_source[source] = seen + 1
            self._rows += 1
            left_out, self._pending = self._pending, 0
            return left_out

    def collect(self) -> Iterator[CounterMetricFamily]:
        yield CounterMetricFamily(
            "skyring_audit_unauthenticated_writes", "writes with no valid token (each one audited or counted)",
            value=float(self.writes),
        )  # fmt: skip
        yield CounterMetricFamily(
            "skyring_audit_unauthenticated_suppressed",
            "unauthenticated writes whose audit row was not stored (rate limit per source and in all)",
            value=float(self.suppressed),
        )


class AuditMiddleware:
    """ASGI middleware auditing writes through the station's event log (``app.state.station.events``,
    :meth:`server.services.events.EventLog.record`; module docstring). ``limit`` bounds the rows of
    unauthenticated writes (a fresh :class:`AnonymousAuditLimit` by default)."""

    def __init__(self, app: ASGIApp, limit: AnonymousAuditLimit | None = None) -> None:
        self.app = app
        self.limit = limit if limit is not None else AnonymousAuditLimit()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in _WRITES:
            await self.app(scope, receive, send)
            return
        scope.setdefault("state", {})
        started_ns = time.time_ns()
        status = 500
        body = bytearray()
        json_body = False

        async def capture(message: Message) -> None:
            nonlocal status, json_body
            if message["type"] == "http.response.start":
                status = int(message["status"])
                headers = dict(message.get("headers", []))
                json_body = headers.get(b"content-type", b"").startswith(b"application/json")
            elif message["type"] == "http.response.body" and json_body and len(body) < _MAX_CAPTURE:
                body.extend(message.get("body", b"")[: _MAX_CAPTURE - len(body)])
            await send(message)

        try:
            await self.app(scope, receive, capture)
        finally:
            try:
                await self._record(scope, status, bytes(body), started_ns)
            except Exception:  # auditing must never turn a response into an error
                log.exception("audit of %s %s failed", scope["method"], scope.get("path"))

    async def _record(self, scope: Scope, status: int, body: bytes, started_ns: int) -> None:
        app = scope.get("app")
        station = getattr(getattr(app, "state", None), "station", None)
        events = getattr(station, "events", None)
        if events is None:
            return
        principal = scope.get("state", {}).get("principal")
        left_out = None
        if principal is None:
            client = scope.get("client")
            left_out = self.limit.admit(str(client[0]) if client else "?")
            if left_out is None:
                return
        actor = getattr(principal, "name", None) or "anonymous"
        parsed: dict[str, Any] = {}
        if body:
            try:
                loaded = json.loads(body)
                parsed = loaded if isinstance(loaded, dict) else {}
            except ValueError:
                parsed = {}
        path_params = scope.get("path_params") or {}
        mission_id = path_params.get("mission_id")
        route = scope.get("route")
        template = getattr(route, "path", None)
        if mission_id is None and template == "/api/v1/missions" and 200 <= status < 300:
            mission_id = parsed.get("id")
        ok = 200 <= status < 300
        code = parsed.get("code") if not ok else None
        detail: dict[str, Any] = {
            "method": scope["method"],
            "path": scope.get("path"),
            "route": template,
            "status": status,
            "role": getattr(principal, "role", None),
            "actor_token_id": getattr(principal, "token_id", None),
        }
        if left_out:
            detail["suppressed_before"] = left_out
        detail.update(scope.get("state", {}).get(_NOTE_KEY, {}))
        for key in ("uav_id", "token_id"):
            if key in path_params:
                detail[key] = path_params[key]
        if not ok and isinstance(parsed.get("detail"), str):
            detail["error"] = parsed["detail"][:500]
        result = "ok" if ok else f"{status} {code or 'error'}"
        await asyncio.to_thread(
            events.record,
            f"audit.{scope['method'].lower()}",
            mission_id=_valid_id(mission_id),
            detail=detail,
            actor=actor,
            result=result,
            stamp_ns=started_ns,
        )


def _valid_id(value: object) -> str | None:
    """``value`` if it is a usable mission id (a path may carry anything), else None."""
    if not isinstance(value, str):
        return None
    try:
        return validate_id(value, what="mission id")
    except ValueError:
        return None
