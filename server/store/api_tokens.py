"""Repository functions of API tokens (``api_tokens``): generated and static tokens, lookup,
revocation. The token format and hashing are :mod:`server.store.tokens`.

Conventions: :mod:`server.store.repo` (an ``Executor`` in, no commit, frozen records out).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Final, cast

from sqlalchemy import Table, func, insert, select, update

from server.store.errors import AlreadyExists, LastAdmin
from server.store.models import API_ROLES, ApiRole, ApiToken
from server.store.records import NewToken, TokenRecord
from server.store.sql import Executor
from server.store.tokens import (
    STATIC_ID_PREFIX,
    format_token,
    generate_token,
    hash_secret,
    new_static_id,
    parse_token,
    static_token_problem,
    verify_secret,
)
from server.store.types import utc_now

__all__ = [
    "count_active_admins",
    "create_static_token",
    "create_token",
    "find_static_token",
    "get_token",
    "list_tokens",
    "lookup_token",
    "revoke_token",
    "touch_token",
    "verify_token",
]

_tokens = cast(Table, ApiToken.__table__)
_TOKEN_COLUMNS: Final = tuple(_tokens.c[n] for n in ("id", "name", "role", "created_at", "revoked_at", "last_used_at"))


def create_token(conn: Executor, name: str, role: ApiRole) -> NewToken:
    """Create a token; the returned :class:`NewToken` holds the plaintext, which is not
    stored anywhere (only a salted hash is) and cannot be recovered later."""
    if role not in API_ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(API_ROLES)}")
    name = name.strip()
    if not 1 <= len(name) <= 200:
        raise ValueError("token name must be 1..200 characters")
    parts = generate_token()
    record = TokenRecord(
        id=parts.token_id, name=name, role=role, created_at=utc_now(), revoked_at=None, last_used_at=None
    )
    conn.execute(
        insert(_tokens).values(
            id=record.id, name=name, role=role, token_hash=hash_secret(parts.secret), created_at=record.created_at
        )
    )
    return NewToken(record=record, plaintext=format_token(parts))


def verify_token(conn: Executor, token: str, *, touch: bool = False) -> ApiRole | None:
    """The role of a valid token; None if it is malformed, unknown, revoked or wrong.
    With ``touch``, a valid token's ``last_used_at`` is set to now."""
    record = lookup_token(conn, token, touch=touch)
    return None if record is None else record.role


def lookup_token(conn: Executor, token: str, *, touch: bool = False) -> TokenRecord | None:
    """The record of a valid, active token (generated or static); None otherwise.

    A ``skr_`` token is looked up by its id; any other string is checked against the active
    static tokens (:mod:`server.store.tokens`; there are a handful at most). With ``touch``,
    the token's ``last_used_at`` is set to now (the returned record holds the old value)."""
    parts = parse_token(token)
    if parts is not None:
        stmt = select(*_TOKEN_COLUMNS, _tokens.c.token_hash).where(_tokens.c.id == parts.token_id)
        rows = [r for r in conn.execute(stmt) if r.revoked_at is None and verify_secret(parts.secret, r.token_hash)]
    elif static_token_problem(token) is None:
        rows = [r for r in conn.execute(_static_rows(active_only=True)) if verify_secret(token, r.token_hash)]
    else:
        return None
    if not rows:
        return None
    record = _token_record(rows[0])
    if touch:
        touch_token(conn, record.id)
    return record


def create_static_token(conn: Executor, token: str, name: str, role: ApiRole) -> TokenRecord:
    """Store an operator-chosen token (e.g. ``SKYRING_ADMIN_TOKEN``), hashed, under a random
    ``static-`` id. ValueError if it cannot be a static token or the name/role is bad;
    :class:`AlreadyExists` if this token is stored already (revoked or not)."""
    problem = static_token_problem(token)
    if problem is not None:
        raise ValueError(f"static token {problem}")
    if role not in API_ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(API_ROLES)}")
    name = name.strip()
    if not 1 <= len(name) <= 200:
        raise ValueError("token name must be 1..200 characters")
    existing = find_static_token(conn, token)
    if existing is not None:
        raise AlreadyExists(f"this static token is stored already as {existing.id!r}")
    record = TokenRecord(
        id=new_static_id(), name=name, role=role, created_at=utc_now(), revoked_at=None, last_used_at=None
    )
    conn.execute(
        insert(_tokens).values(
            id=record.id, name=name, role=role, token_hash=hash_secret(token), created_at=record.created_at
        )
    )
    return record


def find_static_token(conn: Executor, token: str) -> TokenRecord | None:
    """The stored static token equal to ``token``, revoked ones included; None if there is none."""
    if static_token_problem(token) is not None:
        return None
    for row in conn.execute(_static_rows(active_only=False)):
        if verify_secret(token, row.token_hash):
            return _token_record(row)
    return None


def get_token(conn: Executor, token_id: str) -> TokenRecord | None:
    """One token's record (revoked or not), without its hash; None if there is no such id."""
    row = conn.execute(select(*_TOKEN_COLUMNS).where(_tokens.c.id == token_id)).one_or_none()
    return None if row is None else TokenRecord(**row._asdict())


def count_active_admins(conn: Executor) -> int:
    """How many admin tokens are not revoked."""
    stmt = select(func.count()).select_from(_tokens).where(_tokens.c.role == "admin", _tokens.c.revoked_at.is_(None))
    return int(conn.execute(stmt).scalar_one())


def revoke_token(conn: Executor, token_id: str, *, at: datetime | None = None, keep_last_admin: bool = False) -> bool:
    """Revoke a token by id; False if there is no such active token.

    With ``keep_last_admin``, raise :class:`LastAdmin` instead of revoking the only active
    admin token. The active admin rows are locked first (``SELECT ... FOR UPDATE`` on
    PostgreSQL; SQLite serialises writers), so two concurrent revocations cannot both pass the
    check and leave no admin."""
    if keep_last_admin:
        admins = select(_tokens.c.id).where(_tokens.c.role == "admin", _tokens.c.revoked_at.is_(None))
        if list(conn.execute(admins.with_for_update()).scalars()) == [token_id]:
            raise LastAdmin(token_id)
    stmt = (
        update(_tokens)
        .where(_tokens.c.id == token_id, _tokens.c.revoked_at.is_(None))
        .values(revoked_at=utc_now() if at is None else at)
        .returning(_tokens.c.id)
    )
    return conn.execute(stmt).one_or_none() is not None


def touch_token(conn: Executor, token_id: str, *, at: datetime | None = None) -> bool:
    """Set a token's ``last_used_at`` (default now); False if there is no such token."""
    stmt = (
        update(_tokens)
        .where(_tokens.c.id == token_id)
        .values(last_used_at=utc_now() if at is None else at)
        .returning(_tokens.c.id)
    )
    return conn.execute(stmt).one_or_none() is not None


def _static_rows(*, active_only: bool) -> Any:
    static = _tokens.c.id.startswith(STATIC_ID_PREFIX, autoescape=True)
    stmt = select(*_TOKEN_COLUMNS, _tokens.c.token_hash).where(static)
    return stmt.where(_tokens.c.revoked_at.is_(None)) if active_only else stmt.order_by(_tokens.c.created_at)


def _token_record(row: Any) -> TokenRecord:
    return TokenRecord(**{c.name: getattr(row, c.name) for c in _TOKEN_COLUMNS})


def list_tokens(conn: Executor) -> list[TokenRecord]:
    """All tokens (revoked ones included), oldest first, without their hashes."""
    stmt = select(*_TOKEN_COLUMNS).order_by(_tokens.c.created_at, _tokens.c.id)
    return [TokenRecord(**r._asdict()) for r in conn.execute(stmt)]
