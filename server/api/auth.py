"""API authentication and roles (issue "Auth", DESIGN §5, tokens stored hashed per §6).

Callers present ``Authorization: Bearer <token>`` (the WebSocket may use a ``token`` query
parameter instead, :func:`token_from`). Roles are ordered ``viewer < operator < admin`` and a
role may do everything a lower one may: a viewer reads and subscribes; an operator also
creates, starts, aborts and commands; an admin also manages tokens.

* :class:`Authenticator` turns a token into a :class:`Principal`, with a small TTL cache of
  verified tokens so that a request does not hit the database each time. The cache is keyed
  by SHA-256 of the token, never the plaintext. :meth:`Authenticator.revoke` drops the
  revoked token from the cache at once; a token revoked by another process is refused at
  the latest ``cache_ttl_s`` later. ``last_used_at`` is written at most once per cache
  period (on each cache miss). With auth disabled every caller is :data:`ANONYMOUS_ADMIN`.
  It also holds the one-use WebSocket tickets (:attr:`Authenticator.tickets`,
  :meth:`Authenticator.redeem_ticket`); forgetting a token drops its tickets.
* :meth:`Authenticator.bootstrap_admin` makes sure the first start leaves an admin token:
  ``SKYRING_ADMIN_TOKEN`` stored as a static token (:mod:`server.store.tokens`), or a
  generated one whose plaintext the caller prints once.
* :func:`require` and the ``Annotated`` aliases :data:`Viewer`, :data:`Operator`,
  :data:`Admin` are the FastAPI dependencies. 401 ``unauthorized`` (with
  ``WWW-Authenticate: Bearer``) means "who are you?": no header, a malformed one, or an
  unknown, revoked or mistyped token. 403 ``forbidden`` means "known, but your role may not".
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Final, cast

from fastapi import Depends
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Engine
from starlette.requests import HTTPConnection, Request

from server.api.errors import ApiError
from server.services.tickets import TicketBook
from server.store import repo
from server.store.db import writes
from server.store.errors import AlreadyExists
from server.store.models import API_ROLES, ApiRole

__all__ = [
    "ANONYMOUS_ADMIN",
    "BOOTSTRAP_ADMIN_NAME",
    "ENV_ADMIN_NAME",
    "Admin",
    "Authenticator",
    "Operator",
    "Principal",
    "Viewer",
    "authorize",
    "bearer_token",
    "require",
    "role_allows",
    "route_refusal",
    "token_from",
]

log = logging.getLogger("skyring.server.auth")

ENV_ADMIN_NAME: Final = "SKYRING_ADMIN_TOKEN"
"""Name of the token row that holds the operator's ``SKYRING_ADMIN_TOKEN``."""
BOOTSTRAP_ADMIN_NAME: Final = "bootstrap admin"
"""Name of the admin token generated at first start when no ``SKYRING_ADMIN_TOKEN`` is set."""
_RANK: Final[dict[ApiRole, int]] = {role: rank for rank, role in enumerate(API_ROLES)}
_UNAUTHORIZED_HEADERS: Final = {"WWW-Authenticate": "Bearer"}
MISSING_HEADER: Final = "missing Authorization header: send 'Authorization: Bearer <token>'"
MALFORMED_HEADER: Final = "malformed Authorization header: expected 'Bearer <token>'"
INVALID_TOKEN: Final = "invalid token: unknown, revoked or mistyped"


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's name and role, and its id (None when auth is disabled)."""

    name: str
    role: ApiRole
    token_id: str | None


ANONYMOUS_ADMIN: Final = Principal(name="anonymous", role="admin", token_id=None)
"""Every caller when auth is disabled (loopback only, enforced by server.settings)."""


def role_allows(have: ApiRole, need: ApiRole) -> bool:
    """Whether role ``have`` may do what needs role ``need`` (viewer < operator < admin)."""
    return _RANK[have] >= _RANK[need]


@dataclass(frozen=True, slots=True)
class _Entry:
    principal: Principal
    expires_s: float


class Authenticator:
    """Tokens to principals over one store engine, with a TTL cache (module docstring).

    ``clock`` is monotonic seconds (injectable for tests); ``max_entries`` bounds the cache
    (expired entries go first, then the oldest). Thread-safe: the cache is guarded by a lock,
    and database look-ups run outside it.
    """

    def __init__(
        self,
        engine: Engine,
        *,
        enabled: bool = True,
        cache_ttl_s: float = 30.0,
        clock: Callable[[], float] = time.monotonic,
        max_entries: int = 1024,
    ) -> None:
        if not cache_ttl_s >= 0:
            raise ValueError(f"cache_ttl_s must be >= 0, not {cache_ttl_s}")
        if max_entries < 1:
            raise ValueError(f"max_entries must be >= 1, not {max_entries}")
        self._engine = engine
        self._enabled = enabled
        self._ttl_s = cache_ttl_s
        self._clock = clock
        self._max_entries = max_entries
        self._lock = threading.Lock()
        self._cache: dict[str, _Entry] = {}
        self._generation = 0  # bumped by every invalidation; a look-up that raced one is not cached
        self.tickets: TicketBook[Principal] = TicketBook(clock=clock)
        """One-use WebSocket tickets (:mod:`server.services.tickets`); a revoked token's go with it."""

    @property
    def enabled(self) -> bool:
        """False when auth is disabled: every caller is :data:`ANONYMOUS_ADMIN`."""
        return self._enabled

    @property
    def engine(self) -> Engine:
        return self._engine

    def authenticate(self, token: str | None) -> Principal | None:
        """The principal of a valid, active token; None for a missing, unknown or revoked one."""
        if not self._enabled:
            return ANONYMOUS_ADMIN
        if not token:
            return None
        key = hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()
        with self._lock:
            entry = self._cache.get(key)
            if entry is not None and entry.expires_s > self._clock():
                return entry.principal
            self._cache.pop(key, None)
            generation = self._generation
        with writes(self._engine).begin() as conn:
            record = repo.lookup_token(conn, token, touch=True)
        if record is None:
            return None
        principal = Principal(name=record.name, role=record.role, token_id=record.id)
        with self._lock:
            if generation == self._generation and self._ttl_s > 0:
                self._store(key, _Entry(principal, self._clock() + self._ttl_s))
        return principal

    def redeem_ticket(self, ticket: str) -> Principal | None:
        """The principal a one-use WebSocket ticket was issued to (the ticket is used up), or None."""
        if not self._enabled:
            return ANONYMOUS_ADMIN
        return self.tickets.redeem(ticket)

    def revoke(self, token_id: str, *, keep_last_admin: bool = True) -> bool:
        """Revoke a token and drop it from the cache; False if there is no such active token.

        With ``keep_last_admin`` (the default) :class:`~server.store.errors.LastAdmin` is raised
        instead of revoking the only active admin token."""
        with writes(self._engine).begin() as conn:
            revoked = repo.revoke_token(conn, token_id, keep_last_admin=keep_last_admin)
        self.forget(token_id)
        return revoked

    def forget(self, token_id: str) -> None:
        """Drop a token's cache entries (e.g. after it was revoked by other means)."""
        with self._lock:
            self._generation += 1
            for key in [k for k, e in self._cache.items() if e.principal.token_id == token_id]:
                del self._cache[key]
        self.tickets.forget(token_id)

    def clear(self) -> None:
        """Drop the whole cache."""
        with self._lock:
            self._generation += 1
            self._cache.clear()
        self.tickets.clear()

    def bootstrap_admin(self, admin_token: str | None) -> str | None:
        """Make sure an admin token exists (first start); the plaintext to print once, or None.

        ``admin_token`` (``SKYRING_ADMIN_TOKEN``) is stored as a static admin token unless it is
        stored already — also when it was revoked since: a restart does not undo a revocation.
        Without it, an admin token is generated when no active admin exists and its plaintext
        returned, for the caller to print this once. Idempotent across restarts. ValueError if
        ``admin_token`` cannot be a static token. Nothing happens while auth is disabled.
        """
        if not self._enabled:
            return None
        with writes(self._engine).begin() as conn:
            if admin_token is not None:
                try:
                    record = repo.create_static_token(conn, admin_token, ENV_ADMIN_NAME, "admin")
                except AlreadyExists:
                    existing = repo.find_static_token(conn, admin_token)
                    if existing is not None and existing.revoked_at is not None:
                        log.warning("SKYRING_ADMIN_TOKEN was revoked (token %s); it stays refused", existing.id)
                    return None
                log.info("stored SKYRING_ADMIN_TOKEN as admin token %s", record.id)
                return None
            if repo.count_active_admins(conn) > 0:
                return None
            new = repo.create_token(conn, BOOTSTRAP_ADMIN_NAME, "admin")
        log.warning("no admin token existed: created admin token %s (its plaintext is shown once)", new.record.id)
        return new.plaintext

    def _store(self, key: str, entry: _Entry) -> None:
        if key not in self._cache and len(self._cache) >= self._max_entries:
            now = self._clock()
            for k in [k for k, e in self._cache.items() if e.expires_s <= now]:
                del self._cache[k]
            while len(self._cache) >= self._max_entries:
                del self._cache[next(iter(self._cache))]
        self._cache[key] = entry


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header value; None if absent or malformed."""
    if not authorization:
        return None
    scheme, _, token = authorization.partition(" ")
    token = token.strip()
    return token if scheme.lower() == "bearer" and token else None


def token_from(headers: Mapping[str, str], query_params: Mapping[str, str]) -> str | None:
    """The token of a request or WebSocket handshake: the ``Authorization`` header when there is
    one (None if it is malformed), else the ``token`` query parameter (DESIGN §5)."""
    authorization = headers.get("authorization")
    if authorization is None:
        authorization = headers.get("Authorization")
    if authorization is not None:
        return bearer_token(authorization)
    return query_params.get("token") or None


def authorize(auth: Authenticator, token: str | None, role: ApiRole, *, action: str, header: bool = True) -> Principal:
    """The principal for ``token`` if its role allows ``action`` (needing ``role``).

    Raises :class:`~server.api.errors.ApiError` 401 ``unauthorized`` when ``token`` is None or
    invalid (``header`` picks the wording for a missing one), 403 ``forbidden`` when the role
    is too low. The WebSocket route calls this with :func:`token_from`'s result."""
    if not auth.enabled:
        return ANONYMOUS_ADMIN
    if token is None:
        detail = MISSING_HEADER if header else "missing token: send 'Authorization: Bearer <token>' or ?token="
        raise ApiError(401, detail, "unauthorized", headers=_UNAUTHORIZED_HEADERS)
    principal = auth.authenticate(token)
    if principal is None:
        raise ApiError(401, INVALID_TOKEN, "unauthorized", headers=_UNAUTHORIZED_HEADERS)
    if not role_allows(principal.role, role):
        raise ApiError(403, f"role {principal.role} may not {action}; needs {role}", "forbidden")
    return principal


_BEARER: Final = HTTPBearer(
    auto_error=False,
    scheme_name="bearer",
    description="An API token (`skr_...`, or SKYRING_ADMIN_TOKEN): `Authorization: Bearer <token>`.",
)


def require(role: ApiRole) -> Callable[..., Principal]:
    """A FastAPI dependency admitting callers whose role is at least ``role``.

    It reads the Authenticator at ``app.state.station.auth``, stores the principal in
    ``request.state.principal`` (for the audit log) and returns it; errors as in
    :func:`authorize`, with the detail naming what was wrong."""
    if role not in API_ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(API_ROLES)}")

    def dependency(
        conn: HTTPConnection, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_BEARER)]
    ) -> Principal:
        auth = cast(Authenticator, conn.app.state.station.auth)
        token = credentials.credentials if credentials is not None else None
        if token is None and auth.enabled and conn.headers.get("authorization") is not None:
            raise ApiError(401, MALFORMED_HEADER, "unauthorized", headers=_UNAUTHORIZED_HEADERS)
        method = conn.scope.get("method", "WS")
        if auth.enabled and token is not None:
            known = auth.authenticate(token)  # cached: authorize() below does not hit the store again
            if known is not None:
                conn.state.principal = known  # the audit names who was refused, too
        principal = authorize(auth, token, role, action=f"{method} {conn.url.path}")
        conn.state.principal = principal
        return principal

    dependency.__name__ = f"require_{role}"
    dependency.__qualname__ = dependency.__name__
    dependency.required_role = role  # type: ignore[attr-defined]  # found by route_refusal
    return dependency


def _role_dependency(dependant: Any) -> Callable[..., Principal] | None:
    """The :func:`require` dependency somewhere in a route's dependency tree, if any."""
    for dep in getattr(dependant, "dependencies", ()):
        if getattr(dep.call, "required_role", None) is not None:
            return cast(Callable[..., Principal], dep.call)
        found = _role_dependency(dep)
        if found is not None:
            return found
    return None


async def route_refusal(request: Request) -> ApiError | None:
    """The 401/403 the matched route's role check gives this request, or None if it passes.

    Asked before the route reads the body (:class:`server.api.gate.GateMiddleware`) and again for
    requests that failed validation (:func:`server.api.errors.install_error_handlers`): the caller
    is judged before its body, and the audit learns who it was."""
    check = _role_dependency(getattr(request.scope.get("route"), "dependant", None))
    if check is None:
        return None
    credentials = await _BEARER(request)
    return await asyncio.to_thread(_refusal, check, request, credentials)


def _refusal(
    check: Callable[..., Principal], request: Request, credentials: HTTPAuthorizationCredentials | None
) -> ApiError | None:
    """The ApiError ``check`` raises, or None (in a worker thread: a token look-up may hit the store)."""
    try:
        check(request, credentials)
    except ApiError as e:
        return e
    return None


Viewer = Annotated[Principal, Depends(require("viewer"))]
"""A route parameter admitting viewers and above."""
Operator = Annotated[Principal, Depends(require("operator"))]
"""A route parameter admitting operators and admins."""
Admin = Annotated[Principal, Depends(require("admin"))]
"""A route parameter admitting admins only."""
