"""The API tokens service: list, create, revoke (issue "Auth", DESIGN §6 ``api_tokens``).

:class:`TokenService` is stateless over the store and the token cache: revocation goes through
the :class:`Revoker` (the API's ``Authenticator``), so that its cache forgets the token at once.
Refusals: :class:`~server.services.errors.TokenNotFound` (no such token, or revoked already) and
:class:`~server.services.errors.LastAdminToken` (the only active admin token).
"""

from __future__ import annotations

from typing import Protocol

from sqlalchemy import Engine

from server.services.errors import LastAdminToken, TokenNotFound
from server.store import ApiRole, NewToken, TokenRecord, repo, writes
from server.store.errors import LastAdmin

__all__ = ["Revoker", "TokenService"]


class Revoker(Protocol):
    """Revokes a token and forgets it from its cache; False when there is no such active token."""

    def revoke(self, token_id: str) -> bool: ...


class TokenService:
    """API tokens (module docstring)."""

    def __init__(self, engine: Engine, revoker: Revoker) -> None:
        self.engine = engine
        self.revoker = revoker

    def all(self) -> list[TokenRecord]:
        """Every token, oldest first, revoked ones included (never a hash)."""
        with self.engine.connect() as conn:
            return repo.list_tokens(conn)

    def create(self, name: str, role: ApiRole) -> NewToken:
        """A new token; its plaintext is in the answer only."""
        with writes(self.engine).begin() as conn:
            return repo.create_token(conn, name, role)

    def revoke(self, token_id: str) -> None:
        """Revoke a token at once: :class:`LastAdminToken` for the only active admin token,
        :class:`TokenNotFound` when there is no such token or it is revoked already."""
        try:
            revoked = self.revoker.revoke(token_id)
        except LastAdmin as e:
            raise LastAdminToken(str(e)) from None
        if not revoked:
            with self.engine.connect() as conn:
                record = repo.get_token(conn, token_id)
            raise TokenNotFound(
                f"no token {token_id!r}" if record is None else f"token {token_id!r} is already revoked"
            )
