"""server.api.auth logic: role order, the TTL cache (fake clock), revocation, disabled auth, header parsing.

The Authenticator runs over a real (SQLite file) store; the database look-ups are counted by
wrapping ``repo.lookup_token``. Both backends: tests/integration/server/test_auth_api.py.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine

from server.api.auth import (
    ANONYMOUS_ADMIN,
    Authenticator,
    Principal,
    authorize,
    bearer_token,
    require,
    role_allows,
    token_from,
)
from server.api.errors import ApiError
from server.store import make_engine, repo, upgrade
from server.store.errors import LastAdmin
from server.store.records import NewToken


class FakeClock:
    """Monotonic seconds that move only when told."""

    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture
def engine(tmp_path: Path) -> Iterator[Engine]:
    url = f"sqlite:///{tmp_path / 'auth.db'}"
    upgrade(url)
    e = make_engine(url)
    yield e
    e.dispose()


@pytest.fixture
def lookups(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every token the Authenticator looked up in the database, in order."""
    seen: list[str] = []
    real = repo.lookup_token

    def counting(conn: Any, token: str, *, touch: bool = False) -> Any:
        seen.append(token)
        return real(conn, token, touch=touch)

    monkeypatch.setattr(repo, "lookup_token", counting)
    return seen


def make_token(engine: Engine, name: str = "t", role: str = "viewer") -> NewToken:
    with engine.begin() as conn:
        return repo.create_token(conn, name, role)  # type: ignore[arg-type]


def last_used(engine: Engine, token_id: str) -> Any:
    with engine.connect() as conn:
        record = repo.get_token(conn, token_id)
    assert record is not None
    return record.last_used_at


# --- roles ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("have", "need", "allowed"),
    [
        ("viewer", "viewer", True),
        ("viewer", "operator", False),
        ("viewer", "admin", False),
        ("operator", "viewer", True),
        ("operator", "operator", True),
        ("operator", "admin", False),
        ("admin", "viewer", True),
        ("admin", "operator", True),
        ("admin", "admin", True),
    ],
)
def test_roles_are_ordered_viewer_operator_admin(have: str, need: str, allowed: bool) -> None:
    assert role_allows(have, need) is allowed  # type: ignore[arg-type]


def test_require_refuses_an_unknown_role() -> None:
    with pytest.raises(ValueError, match="unknown role 'root'"):
        require("root")  # type: ignore[arg-type]
    assert require("operator").__name__ == "require_operator"


# --- cache ---------------------------------------------------------------------------


def test_a_valid_token_is_looked_up_once_per_cache_period(engine: Engine, lookups: list[str]) -> None:
    clock = FakeClock()
    tok = make_token(engine, "dash", "operator")
    auth = Authenticator(engine, cache_ttl_s=30.0, clock=clock)
    expected = Principal(name="dash", role="operator", token_id=tok.record.id)

    assert auth.authenticate(tok.plaintext) == expected
    first_use = last_used(engine, tok.record.id)
    assert first_use is not None
    clock.now_s += 29.9
    assert auth.authenticate(tok.plaintext) == expected
    assert len(lookups) == 1
    assert last_used(engine, tok.record.id) == first_use  # touched at most once per cache period

    clock.now_s += 0.1  # the entry expires at exactly ttl
    assert auth.authenticate(tok.plaintext) == expected
    assert len(lookups) == 2
    assert last_used(engine, tok.record.id) >= first_use


def test_the_cache_is_keyed_by_a_hash_never_the_plaintext(engine: Engine) -> None:
    tok = make_token(engine)
    auth = Authenticator(engine, clock=FakeClock())
    assert auth.authenticate(tok.plaintext) is not None
    keys = list(auth._cache)
    assert len(keys) == 1
    secret = tok.plaintext.split("_", 2)[2]  # the whole secret: it may itself contain "_"
    assert tok.plaintext not in keys[0] and secret not in repr(auth._cache)


def test_invalid_tokens_are_not_cached_and_never_valid(engine: Engine, lookups: list[str]) -> None:
    tok = make_token(engine)
    auth = Authenticator(engine, clock=FakeClock())
    wrong = tok.plaintext[:-1] + ("A" if tok.plaintext[-1] != "A" else "B")
    assert auth.authenticate(wrong) is None
    assert auth.authenticate(wrong) is None
    assert auth.authenticate("") is None
    assert auth.authenticate(None) is None
    assert lookups == [wrong, wrong]
    assert auth._cache == {}


def test_zero_ttl_disables_the_cache(engine: Engine, lookups: list[str]) -> None:
    tok = make_token(engine)
    auth = Authenticator(engine, cache_ttl_s=0.0, clock=FakeClock())
    for _ in range(3):
        assert auth.authenticate(tok.plaintext) is not None
    assert len(lookups) == 3


def test_the_cache_is_bounded(engine: Engine) -> None:
    clock = FakeClock()
    tokens = [make_token(engine, f"t{i}") for i in range(5)]
    auth = Authenticator(engine, clock=clock, max_entries=2)
    for tok in tokens:
        assert auth.authenticate(tok.plaintext) is not None
        assert len(auth._cache) <= 2
    assert [auth.authenticate(t.plaintext) is not None for t in tokens] == [True] * 5


@pytest.mark.parametrize("kwargs", [{"cache_ttl_s": -1.0}, {"cache_ttl_s": float("nan")}, {"max_entries": 0}])
def test_bad_cache_parameters_are_refused(engine: Engine, kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        Authenticator(engine, **kwargs)


# --- revocation ----------------------------------------------------------------------


def test_revoke_through_the_authenticator_takes_effect_at_once(engine: Engine, lookups: list[str]) -> None:
    clock = FakeClock()
    make_token(engine, "admin", "admin")
    tok = make_token(engine, "ci", "operator")
    other = make_token(engine, "dash", "viewer")
    auth = Authenticator(engine, clock=clock)
    assert auth.authenticate(tok.plaintext) is not None
    assert auth.authenticate(other.plaintext) is not None

    assert auth.revoke(tok.record.id) is True
    assert auth.authenticate(tok.plaintext) is None  # same instant: the cache entry is gone
    assert auth.revoke(tok.record.id) is False  # already revoked
    assert auth.revoke("0" * 16) is False
    n = len(lookups)
    assert auth.authenticate(other.plaintext) is not None  # other entries stay cached
    assert len(lookups) == n


def test_revocation_elsewhere_is_seen_within_one_cache_period(engine: Engine) -> None:
    clock = FakeClock()
    tok = make_token(engine, "ci", "operator")
    auth = Authenticator(engine, cache_ttl_s=30.0, clock=clock)
    assert auth.authenticate(tok.plaintext) is not None
    with engine.begin() as conn:
        repo.revoke_token(conn, tok.record.id)  # another process, say
    assert auth.authenticate(tok.plaintext) is not None  # still cached: documented bound
    clock.now_s += 30.0
    assert auth.authenticate(tok.plaintext) is None


def test_forget_drops_a_token_revoked_elsewhere(engine: Engine) -> None:
    tok = make_token(engine)
    auth = Authenticator(engine, clock=FakeClock())
    assert auth.authenticate(tok.plaintext) is not None
    with engine.begin() as conn:
        repo.revoke_token(conn, tok.record.id)
    auth.forget(tok.record.id)
    assert auth.authenticate(tok.plaintext) is None


def test_a_lookup_racing_an_invalidation_is_not_cached(engine: Engine, monkeypatch: pytest.MonkeyPatch) -> None:
    """Thread A reads the token from the database while thread B revokes it and drops it from
    the cache: A's (stale) answer must not be cached after B's invalidation."""
    tok = make_token(engine, "ci", "operator")
    auth = Authenticator(engine, clock=FakeClock())
    real = repo.lookup_token
    calls: list[str] = []

    def racing(conn: Any, token: str, *, touch: bool = False) -> Any:
        calls.append(token)
        record = real(conn, token, touch=touch)  # valid when read ...
        if len(calls) == 1:
            auth.forget(tok.record.id)  # ... invalidated before the answer is cached
        return record

    monkeypatch.setattr(repo, "lookup_token", racing)
    assert auth.authenticate(tok.plaintext) is not None  # the in-flight answer
    assert auth.authenticate(tok.plaintext) is not None
    assert len(calls) == 2  # the first answer was not cached: the second call read the database
    assert auth.authenticate(tok.plaintext) is not None
    assert len(calls) == 2  # the second answer was


def test_the_last_admin_is_kept_unless_asked(engine: Engine) -> None:
    admin = make_token(engine, "only", "admin")
    auth = Authenticator(engine, clock=FakeClock())
    assert auth.authenticate(admin.plaintext) is not None
    with pytest.raises(LastAdmin):
        auth.revoke(admin.record.id)
    assert auth.authenticate(admin.plaintext) is not None
    assert auth.revoke(admin.record.id, keep_last_admin=False) is True
    assert auth.authenticate(admin.plaintext) is None


# --- disabled ------------------------------------------------------------------------


def test_disabled_auth_admits_everyone_as_anonymous_admin(engine: Engine, lookups: list[str]) -> None:
    auth = Authenticator(engine, enabled=False)
    assert not auth.enabled
    assert auth.authenticate(None) is ANONYMOUS_ADMIN
    assert auth.authenticate("garbage") is ANONYMOUS_ADMIN
    assert authorize(auth, None, "admin", action="DELETE /x") is ANONYMOUS_ADMIN
    assert Principal(name="anonymous", role="admin", token_id=None) == ANONYMOUS_ADMIN
    assert auth.bootstrap_admin(None) is None
    with engine.connect() as conn:
        assert repo.list_tokens(conn) == []
    assert lookups == []


# --- authorize, header parsing -------------------------------------------------------


def test_authorize_distinguishes_401_from_403(engine: Engine) -> None:
    viewer = make_token(engine, "dash", "viewer")
    auth = Authenticator(engine, clock=FakeClock())
    with pytest.raises(ApiError) as missing:
        authorize(auth, None, "viewer", action="GET /x")
    assert (missing.value.status, missing.value.code) == (401, "unauthorized")
    assert missing.value.detail.startswith("missing Authorization header")
    assert missing.value.headers == {"WWW-Authenticate": "Bearer"}
    with pytest.raises(ApiError) as ws_missing:
        authorize(auth, None, "viewer", action="subscribe", header=False)
    assert ws_missing.value.detail.startswith("missing token")
    with pytest.raises(ApiError) as invalid:
        authorize(auth, "nope", "viewer", action="GET /x")
    assert (invalid.value.status, invalid.value.detail) == (401, "invalid token: unknown, revoked or mistyped")
    with pytest.raises(ApiError) as forbidden:
        authorize(auth, viewer.plaintext, "operator", action="POST /api/v1/missions")
    assert (forbidden.value.status, forbidden.value.code) == (403, "forbidden")
    assert forbidden.value.detail == "role viewer may not POST /api/v1/missions; needs operator"
    assert forbidden.value.headers == {}
    assert authorize(auth, viewer.plaintext, "viewer", action="GET /x").token_id == viewer.record.id


@pytest.mark.parametrize(
    ("header", "token"),
    [
        (None, None),
        ("", None),
        ("Bearer", None),
        ("Bearer ", None),
        ("Basic dXNlcjpwYXNz", None),
        ("Token abc", None),
        ("Bearer abc", "abc"),
        ("bearer abc", "abc"),
        ("BEARER  abc ", "abc"),
    ],
)
def test_bearer_token_parsing(header: str | None, token: str | None) -> None:
    assert bearer_token(header) == token


def test_token_from_prefers_the_header_over_the_query() -> None:
    assert token_from({"authorization": "Bearer h"}, {"token": "q"}) == "h"
    assert token_from({"Authorization": "Bearer h"}, {}) == "h"
    assert token_from({}, {"token": "q"}) == "q"
    assert token_from({}, {"token": ""}) is None
    assert token_from({}, {}) is None
    assert token_from({"authorization": "Basic x"}, {"token": "q"}) is None  # a bad header is not overridden
