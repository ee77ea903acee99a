"""One-use WebSocket tickets (issue 14): a browser authenticates without its token in the URL (DESIGN §5).

``POST /api/v1/ws-tickets`` (any role, with the token in the ``Authorization`` header) issues a
ticket; the browser opens ``/api/v1/ws?ticket=...`` within :data:`TICKET_TTL_S`; the first
connection that presents it gets the principal that asked for it, and the ticket is gone. A
ticket in a URL that ends up in a log or a browser's history is therefore worth nothing (and the
log redacts it anyway, :mod:`server.logredact`).

:class:`TicketBook` is in memory (tickets do not survive a restart; they live 30 s), thread-safe,
keyed by SHA-256 of the ticket (never the plaintext), bounded (:data:`MAX_TICKETS` outstanding:
expired ones go first, then the oldest). :meth:`TicketBook.forget` drops the tickets of a revoked
token (the :class:`~server.api.auth.Authenticator` calls it when it forgets the token).
"""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, Generic, TypeVar

__all__ = ["MAX_TICKETS", "TICKET_PREFIX", "TICKET_TTL_S", "IssuedTicket", "TicketBook"]

TICKET_TTL_S: Final = 30.0
"""A ticket must be used within this many seconds of its issue."""
MAX_TICKETS: Final = 4096
"""Outstanding tickets kept at most."""
TICKET_PREFIX: Final = "skt_"
"""Every ticket starts so (an API token starts with ``skr_``)."""

P = TypeVar("P")


@dataclass(frozen=True, slots=True)
class IssuedTicket:
    """A new ticket: its plaintext (shown once), its lifetime (s) and expiry (UNIX ns)."""

    ticket: str
    expires_in_s: float
    expires_at_ns: int


@dataclass(frozen=True, slots=True)
class _Held(Generic[P]):
    principal: P
    token_id: str | None
    expires_s: float


def _key(ticket: str) -> str:
    return hashlib.sha256(ticket.encode("utf-8", "surrogatepass")).hexdigest()


class TicketBook(Generic[P]):
    """Outstanding one-use tickets (module docstring). ``clock``: monotonic seconds; ``wall_ns``: UNIX ns."""

    def __init__(
        self,
        *,
        ttl_s: float = TICKET_TTL_S,
        max_tickets: int = MAX_TICKETS,
        clock: Callable[[], float] = time.monotonic,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        if not ttl_s > 0:
            raise ValueError(f"ttl_s must be > 0, not {ttl_s}")
        if max_tickets < 1:
            raise ValueError(f"max_tickets must be >= 1, not {max_tickets}")
        self.ttl_s = ttl_s
        self._max = max_tickets
        self._clock = clock
        self._wall_ns = wall_ns
        self._lock = threading.Lock()
        self._held: dict[str, _Held[P]] = {}

    def __len__(self) -> int:
        with self._lock:
            return len(self._held)

    def issue(self, principal: P, *, token_id: str | None) -> IssuedTicket:
        """A new ticket for ``principal`` (whose API token is ``token_id``)."""
        ticket = TICKET_PREFIX + secrets.token_urlsafe(32)
        now = self._clock()
        with self._lock:
            if len(self._held) >= self._max:
                for k in [k for k, h in self._held.items() if h.expires_s <= now]:
                    del self._held[k]
                while len(self._held) >= self._max:
                    del self._held[next(iter(self._held))]
            self._held[_key(ticket)] = _Held(principal, token_id, now + self.ttl_s)
        return IssuedTicket(ticket, self.ttl_s, self._wall_ns() + round(self.ttl_s * 1e9))

    def redeem(self, ticket: str) -> P | None:
        """The principal of a valid ticket, which is used up; None for an unknown, used or expired one."""
        with self._lock:
            held = self._held.pop(_key(ticket), None)
        if held is None or held.expires_s <= self._clock():
            return None
        return held.principal

    def forget(self, token_id: str) -> int:
        """Drop the tickets issued to ``token_id`` (revoked); returns how many."""
        with self._lock:
            gone = [k for k, h in self._held.items() if h.token_id == token_id]
            for k in gone:
                del self._held[k]
        return len(gone)

    def clear(self) -> None:
        """Drop every ticket."""
        with self._lock:
            self._held.clear()
