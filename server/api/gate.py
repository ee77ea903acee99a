"""The caller first: an HTTP request's caller is judged before its route reads the body (DESIGN §5).

FastAPI decodes a request's body before it runs any dependency, so the role check of
:func:`server.api.auth.require` alone would tell a caller with no token about its body (a 422, or
a 400 for a body that is not UTF-8) instead of refusing it. :class:`GateMiddleware`, a pure ASGI
middleware placed inside the audit (:class:`server.api.audit.AuditMiddleware`), does two things:

* it wraps ``receive``: the first time the route asks for the body — after the router picked the
  route, before a byte of the body is read — the route's role check runs
  (:func:`server.api.auth.route_refusal`), and its 401 / 403 is the answer. A caller who passes
  gets the body decoded only then (not UTF-8, not JSON: 422 ``invalid_body``, :mod:`server.api.errors`).
  Routes without a body judge the caller in their dependency, as before any parameter is used;
* it bounds request bodies to :data:`MAX_BODY_BYTES` (413 ``too_large``): a declared
  ``Content-Length`` over the bound is refused before a byte is read, a streamed body as soon as
  it passes the bound — in both cases after the caller was judged;
* for a write carrying a valid token, it names the caller in the request state (``principal``)
  before the app runs, so the audit records who sent a 405, a 404 or a refused write.

While the station is starting (no ``app.state.station``) requests pass through (routes answer 503).
"""

from __future__ import annotations

import asyncio
from typing import Any

from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.api.auth import Authenticator, bearer_token, route_refusal

__all__ = ["MAX_BODY_BYTES", "GateMiddleware"]

_WRITES = frozenset({"POST", "PUT", "PATCH", "DELETE"})
MAX_BODY_BYTES = 16 * 1024 * 1024
"""Largest request body (bytes): a MissionSpec of 100 000 UAVs, the most it may list, is ~10 MB."""


class GateMiddleware:
    """ASGI middleware judging each HTTP request's caller before its body is read (module docstring)."""

    def __init__(self, app: ASGIApp, max_body_bytes: int = MAX_BODY_BYTES) -> None:
        if max_body_bytes < 1:
            raise ValueError(f"max_body_bytes must be >= 1, not {max_body_bytes}")
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        app: Any = scope.get("app")
        auth = getattr(getattr(getattr(app, "state", None), "station", None), "auth", None)
        if scope["type"] != "http" or not isinstance(auth, Authenticator):
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        if scope["method"] in _WRITES and request.headers.get("authorization") is not None:
            await asyncio.to_thread(_identify, auth, request)  # a token look-up may hit the store
        judged = False
        read = 0
        limit = self.max_body_bytes
        too_large = f"request body over {limit} bytes"

        async def receive_after_judging() -> Message:
            nonlocal judged, read
            if not judged:
                judged = True
                refused = await route_refusal(request)  # scope["route"]: the router has picked it
                if refused is not None:  # FastAPI lets an HTTPException from the body read through
                    raise HTTPException(refused.status, refused.detail, headers=refused.headers)
                if _declared_length(request) > limit:
                    raise HTTPException(413, too_large)
            message = await receive()
            read += len(message.get("body", b""))
            if read > limit:
                raise HTTPException(413, too_large)
            return message

        await self.app(scope, receive_after_judging, send)


def _identify(auth: Authenticator, request: Request) -> None:
    """Name the caller of a valid token in ``request.state.principal`` (for the audit); else nothing."""
    token = bearer_token(request.headers.get("authorization"))
    principal = auth.authenticate(token) if token is not None else None
    if principal is not None:
        request.state.principal = principal


def _declared_length(request: Request) -> int:
    """The request's ``Content-Length`` (0 when absent or not a number: the bytes read then count)."""
    try:
        return int(request.headers.get("content-length", "0"))
    except ValueError:
        return 0
