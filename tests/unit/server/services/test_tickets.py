"""One-use WebSocket tickets (server.services.tickets, issue 14): single use, 30 s, bounded, revocable."""

from __future__ import annotations

import pytest

from server.services.tickets import TICKET_PREFIX, TICKET_TTL_S, TicketBook


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_ticket_is_used_once_within_its_lifetime() -> None:
    clock = Clock()
    book: TicketBook[str] = TicketBook(clock=clock, wall_ns=lambda: 1_000)
    issued = book.issue("alice", token_id="t1")
    assert issued.ticket.startswith(TICKET_PREFIX) and len(issued.ticket) > 40
    assert (issued.expires_in_s, issued.expires_at_ns) == (TICKET_TTL_S, 1_000 + 30_000_000_000)
    assert book.redeem(issued.ticket) == "alice"
    assert book.redeem(issued.ticket) is None  # used up
    late = book.issue("bob", token_id="t2")
    clock.now += TICKET_TTL_S
    assert book.redeem(late.ticket) is None  # expired
    assert book.redeem("skt_unknown") is None and len(book) == 0


def test_tickets_of_a_revoked_token_are_forgotten_and_the_book_is_bounded() -> None:
    book: TicketBook[str] = TicketBook(max_tickets=3)
    a = [book.issue("a", token_id="ta") for _ in range(2)]
    b = book.issue("b", token_id="tb")
    assert book.forget("ta") == 2 and all(book.redeem(t.ticket) is None for t in a)
    more = [book.issue(f"c{i}", token_id="tc") for i in range(3)]  # the oldest (b) goes
    assert len(book) == 3 and book.redeem(b.ticket) is None
    assert [book.redeem(t.ticket) for t in more] == ["c0", "c1", "c2"]
    with pytest.raises(ValueError, match="ttl_s"):
        TicketBook(ttl_s=0)
