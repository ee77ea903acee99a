"""Who the caller is, and a one-use ticket for the live feed: `GET /api/v1/whoami`, `POST /api/v1/ws-tickets`.

``whoami`` answers the caller's token name, role and token id (what a console shows and which
controls it offers). ``ws-tickets`` issues a one-use ticket for ``WS /api/v1/ws?ticket=...``, valid
:data:`~server.services.tickets.TICKET_TTL_S` seconds (:mod:`server.services.tickets`), so a
browser need not put its token in a URL. Every role may do both.
"""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, Field

from server.api.auth import Viewer
from server.api.deps import TicketsDep
from server.api.errors import ERROR_RESPONSES

__all__ = ["WhoamiOut", "WsTicketOut", "router"]

router = APIRouter(prefix="/api/v1", tags=["session"], responses={401: ERROR_RESPONSES[401]})


class WhoamiOut(BaseModel):
    """The caller: its token's name, role and id (``anonymous``, ``admin`` and a null id when
    authentication is disabled)."""

    name: str = Field(examples=["dashboard"])
    role: str = Field(examples=["viewer"])
    token_id: str | None = Field(examples=["3f9c2a7b1d0e4c58"])


class WsTicketOut(BaseModel):
    """A one-use ticket for ``WS /api/v1/ws?ticket=...``; shown once."""

    ticket: str = Field(examples=["skt_Q2w8s0cV3yF1kq5mXo2bZ6tL9rJ4hD7nE0aG3pW5uYc"])
    expires_in_s: float = Field(examples=[30.0])
    expires_at_ns: int = Field(description="UNIX ns", examples=[1765700030000000000])


@router.get("/whoami", response_model=WhoamiOut, summary="The caller's token name, role and id")
def whoami(principal: Viewer) -> WhoamiOut:
    return WhoamiOut(name=principal.name, role=principal.role, token_id=principal.token_id)


@router.post(
    "/ws-tickets",
    status_code=201,
    response_model=WsTicketOut,
    summary="A one-use ticket for the WebSocket (valid 30 s): a browser's token stays out of URLs",
)
def create_ws_ticket(tickets: TicketsDep, principal: Viewer) -> WsTicketOut:
    issued = tickets.issue(principal, token_id=principal.token_id)
    return WsTicketOut(ticket=issued.ticket, expires_in_s=issued.expires_in_s, expires_at_ns=issued.expires_at_ns)
