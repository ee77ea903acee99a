"""``WS /api/v1/ws`` — the live mission feed (DESIGN §5): authenticate, then hand the socket to the hub.

The route reads ``websocket.app.state.station`` (:class:`Station`): its ``hub`` serves the
connection and its ``auth`` turns a token or a ticket into a principal. Credentials, first
found wins:

1. the ``Authorization: Bearer <token>`` header (scripts);
2. the subprotocols ``Sec-WebSocket-Protocol: skyring.v1, bearer.<token>`` (browsers, which cannot
   set headers on a WebSocket: ``new WebSocket(url, ["skyring.v1", "bearer." + token])``); the
   server echoes only ``skyring.v1``, so the token is never sent back; ``bearer.`` without
   ``skyring.v1`` is refused (a browser fails a handshake whose answer names none it offered);
3. the ``token`` query parameter (scripts; redacted from every log, :mod:`server.logredact`);
4. a one-use ``ticket`` query parameter from ``POST /api/v1/ws-tickets`` (valid 30 s,
   :mod:`server.services.tickets`).

Every role may subscribe. ``auth.authenticate`` is called even without credentials (an auth with
authentication disabled may accept that), in the thread pool as FastAPI does for sync dependencies.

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

__all__ = [
    "BEARER_PREFIX",
    "CLOSE_UNAUTHORIZED",
    "SUBPROTOCOL",
    "Authenticator",
    "Principal",
    "Station",
    "bearer_token",
    "offered_subprotocols",
    "router",
]

CLOSE_UNAUTHORIZED = 4401
"""Application close code (4000–4999) for a missing or invalid token, after HTTP 401."""
SUBPROTOCOL = "skyring.v1"
"""The subprotocol the server echoes when a client offers it (never the ``bearer.`` one)."""
BEARER_PREFIX = "bearer."

router = APIRouter(tags=["live"])


class Principal(Protocol):
    """Who is connected: a name (for logs) and a role (viewer, operator, admin)."""

    @property
    def name(self) -> str: ...

    @property
    def role(self) -> str: ...


class Authenticator(Protocol):
    """Turns a token (or None), or a one-use ticket, into a principal, None when refused."""

    def authenticate(self, token: str | None) -> Principal | None: ...

    def redeem_ticket(self, ticket: str) -> Principal | None: ...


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


def offered_subprotocols(header: str | None) -> list[str]:
    """The subprotocols of a ``Sec-WebSocket-Protocol`` request header, in order."""
    return [p.strip() for p in (header or "").split(",") if p.strip()]


def _credentials(websocket: WebSocket) -> tuple[str | None, str | None, str | None, str | None]:
    """``(token, ticket, subprotocol to echo, refusal)`` of a handshake (module docstring)."""
    offered = offered_subprotocols(websocket.headers.get("sec-websocket-protocol"))
    echo = SUBPROTOCOL if SUBPROTOCOL in offered else None
    in_subprotocol = next((p[len(BEARER_PREFIX) :] for p in offered if p.startswith(BEARER_PREFIX)), None)
    if in_subprotocol is not None and echo is None:
        return None, None, None, f"offer the {SUBPROTOCOL!r} subprotocol with '{BEARER_PREFIX}<token>'"
    token = bearer_token(websocket.headers.get("authorization"), None) or in_subprotocol
    token = token or websocket.query_params.get("token") or None
    ticket = websocket.query_params.get("ticket") or None
    return token, ticket, echo, None


@router.websocket("/api/v1/ws")
async def live_feed(websocket: WebSocket) -> None:
    """Authenticate, accept, then let the hub run the connection until it closes."""
    station = cast(Station, websocket.app.state.station)
    token, ticket, echo, refusal = _credentials(websocket)
    principal: Principal | None = None
    if refusal is None:
        if token is not None or ticket is None:
            principal = await run_in_threadpool(station.auth.authenticate, token)
        else:
            principal = station.auth.redeem_ticket(ticket)
    await websocket.accept(subprotocol=echo)
    if principal is None:
        if refusal is not None:
            detail = refusal
        elif token is None and ticket is None:
            detail = "missing token: send Authorization: Bearer <token>, the subprotocol bearer.<token>, or ?ticket="
        else:
            detail = "invalid token" if token is not None else "invalid ticket: unknown, used or expired"
        try:
            await websocket.send_text(wm.encode(wm.error(detail)))
            await websocket.close(CLOSE_UNAUTHORIZED, "unauthorized")
        except (OSError, WebSocketDisconnect, WebSocketDisconnected):  # the peer left first: nothing to tell
            pass
        return
    await station.hub.serve(websocket, principal.name, role=principal.role)
