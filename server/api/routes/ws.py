"""``WS /api/v1/ws`` — the live mission feed (DESIGN §5): authenticate, then hand the socket to the hub.

The route reads ``websocket.app.state.station`` (:class:`Station`): its ``hub`` serves the
connection and its ``auth`` turns a token into a principal. The token comes from the
``Authorization: Bearer <token>`` header or, for browsers (which cannot set headers on a
WebSocket), a ``token`` query parameter; the header wins when both are given. Every role may
subscribe. ``auth.authenticate`` is called even without a token (an auth with authentication
disabled may accept that), in the thread pool as FastAPI does for sync dependencies.

Unauthenticated clients are **accepted, sent** ``{"op": "error", "detail": ...}`` **and closed
with code 4401**: a browser cannot see why a handshake was refused with 403 (its ``close``
event only says 1006), but it does see a close code and a message.
"""

from __future__ import annotations

from typing import Protocol, cast

from fastapi import APIRouter, WebSocket
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect, WebSocketDisconnected

from server.hub import messages as wm
from server.hub.fanout import Hub

__all__ = ["CLOSE_UNAUTHORIZED", "Authenticator", "Principal", "Station", "bearer_token", "router"]

CLOSE_UNAUTHORIZED = 4401
"""Application close code (4000–4999) for a missing or invalid token, after HTTP 401."""

router = APIRouter(tags=["live"])


class Principal(Protocol):
    """Who is connected: a name (for logs) and a role (viewer, operator, admin)."""

    @property
    def name(self) -> str: ...

    @property
    def role(self) -> str: ...


class Authenticator(Protocol):
    """Turns a token (or None) into a principal, None when refused."""

    def authenticate(self, token: str | None) -> Principal | None: ...


class Station(Protocol):
    """What the route needs from ``app.state.station``."""

    @property
    def hub(self) -> Hub: ...

    @property
    def auth(self) -> Authenticator: ...


def bearer_token(authorization: str | None, query_token: str | None) -> str | None:
    """The token of ``Authorization: Bearer <token>``, else the ``token`` query parameter, else None."""
    if authorization is not None:
        scheme, _, value = authorization.strip().partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            return value.strip()
    return query_token or None


@router.websocket("/api/v1/ws")
async def live_feed(websocket: WebSocket) -> None:
    """Authenticate, accept, then let the hub run the connection until it closes."""
    station = cast(Station, websocket.app.state.station)
    token = bearer_token(websocket.headers.get("authorization"), websocket.query_params.get("token"))
    principal = await run_in_threadpool(station.auth.authenticate, token)
    await websocket.accept()
    if principal is None:
        detail = "missing token: send Authorization: Bearer <token> or ?token=" if token is None else "invalid token"
        try:
            await websocket.send_text(wm.encode(wm.error(detail)))
            await websocket.close(CLOSE_UNAUTHORIZED, "unauthorized")
        except (OSError, WebSocketDisconnect, WebSocketDisconnected):  # the peer left first: nothing to tell
            pass
        return
    await station.hub.serve(websocket, principal.name)
