"""``/api/v1/tokens``: API token management, admin only (issue "Auth", DESIGN §5–§6).

``GET`` lists every token (revoked ones included) without hashes; ``POST`` creates one and
answers its plaintext this once; ``DELETE /{token_id}`` revokes one (404 ``not_found`` if
there is no such token or it is revoked already, 409 ``last_admin`` for the only active admin
token). Every route calls the :class:`~server.services.tokens.TokenService` (revocation goes
through the Authenticator, so its cache forgets the token at once).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from server.api.audit import note
from server.api.auth import require
from server.api.deps import TokensDep
from server.api.errors import ERROR_RESPONSES
from server.store import TokenRecord
from server.store.models import ApiRole

__all__ = ["TokenCreate", "TokenCreated", "TokenPublic", "router"]

_ERRORS: dict[int | str, dict[str, Any]] = {s: ERROR_RESPONSES[s] for s in (401, 403)}

router = APIRouter(
    prefix="/api/v1/tokens", tags=["tokens"], dependencies=[Depends(require("admin"))], responses=_ERRORS
)

_EXAMPLE: dict[str, Any] = {
    "id": "3f9c2a7b1d0e4c58",
    "name": "dashboard",
    "role": "viewer",
    "created_at": "2026-12-13T16:54:52Z",
    "revoked_at": None,
    "last_used_at": "2026-12-13T17:02:10Z",
}


class TokenCreate(BaseModel):
    """A token to create: a human name (1..200 characters, trimmed) and a role."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"name": "dashboard", "role": "viewer"}]})

    name: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=200)]
    role: ApiRole


class TokenPublic(BaseModel):
    """A token as listed: never its hash nor its plaintext."""

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE]})

    id: str = Field(description="public id (in the token string for generated tokens; `static-...` for env tokens)")
    name: str
    role: ApiRole
    created_at: datetime
    revoked_at: datetime | None
    last_used_at: datetime | None

    @classmethod
    def of(cls, record: TokenRecord) -> TokenPublic:
        return cls(
            id=record.id,
            name=record.name,
            role=record.role,
            created_at=record.created_at,
            revoked_at=record.revoked_at,
            last_used_at=record.last_used_at,
        )


class TokenCreated(TokenPublic):
    """A token just created, with its plaintext: shown this once, not recoverable later."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{**_EXAMPLE, "last_used_at": None, "token": "skr_3f9c2a7b1d0e4c58_..."}]}
    )

    token: str = Field(description="the token; store it now, the server keeps only a hash")


@router.get("", summary="List API tokens")
def list_tokens(tokens: TokensDep) -> list[TokenPublic]:
    """Every token, oldest first, revoked ones included."""
    return [TokenPublic.of(r) for r in tokens.all()]


@router.post("", status_code=201, summary="Create an API token", responses={422: ERROR_RESPONSES[422]})
def create_token(body: TokenCreate, request: Request, tokens: TokensDep) -> TokenCreated:
    """Create a token; the answer holds its plaintext, shown this once."""
    note(request, name=body.name, new_role=body.role)
    new = tokens.create(body.name, body.role)
    note(request, new_token_id=new.record.id)
    return TokenCreated(**TokenPublic.of(new.record).model_dump(), token=new.plaintext)


@router.delete(
    "/{token_id}",
    status_code=204,
    summary="Revoke an API token",
    responses={404: ERROR_RESPONSES[404], 409: ERROR_RESPONSES[409]},
)
def revoke_token(token_id: str, tokens: TokensDep) -> Response:
    """Revoke a token at once; the only active admin token cannot be revoked (409 ``last_admin``)."""
    tokens.revoke(token_id)
    return Response(status_code=204)
