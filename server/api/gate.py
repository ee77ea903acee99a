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

__all__ = ["GateMiddleware"]

_WRITES = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class GateMiddleware:
    """ASGI middleware judging each HTTP request's caller before its body is read (module docstring)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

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

        async def receive_after_judging() -> Message:
            nonlocal judged
            if not judged:
                judged = True
                refused = await route_refusal(request)  # scope["route"]: the router has picked it
                if refused is not None:  # FastAPI lets an HTTPException from the body read through
                    raise HTTPException(refused.status, refused.detail, headers=refused.headers)
            return await receive()

        await self.app(scope, receive_after_judging, send)


def _identify(auth: Authenticator, request: Request) -> None:
    """Name the caller of a valid token in ``request.state.principal`` (for the audit); else nothing."""
    token = bearer_token(request.headers.get("authorization"))
    principal = auth.authenticate(token) if token is not None else None
    if principal is not None:
        request.state.principal = principal
