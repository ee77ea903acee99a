"""Auth over HTTP (issue "Auth", DESIGN §5): the /api/v1/tokens routes and the role
dependencies in a real FastAPI app over a real store, on SQLite and PostgreSQL (the ``engine``
fixture of tests/integration/server/conftest.py), and bootstrap_admin across restarts.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from fastapi import FastAPI, Request
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from server.api.auth import BOOTSTRAP_ADMIN_NAME, ENV_ADMIN_NAME, Authenticator, Operator, Principal, Viewer
from server.api.errors import install_error_handlers
from server.api.routes import tokens
from server.store import repo
from server.store.tokens import parse_token

ENV_TOKEN = "env-admin-token-chosen-by-the-operator-42"
MISSING = "missing Authorization header: send 'Authorization: Bearer <token>'"
MALFORMED = "malformed Authorization header: expected 'Bearer <token>'"
INVALID = "invalid token: unknown, revoked or mistyped"
TOKEN_FIELDS = {"id", "name", "role", "created_at", "revoked_at", "last_used_at"}


@dataclass
class Station:
    """What the routes read from ``app.state.station``."""

    engine: Engine
    auth: Authenticator


def make_app(engine: Engine, auth: Authenticator) -> FastAPI:
    app = FastAPI()
    install_error_handlers(app)
    app.include_router(tokens.router)

    @app.get("/probe/viewer")
    def probe_viewer(principal: Viewer, request: Request) -> dict[str, Any]:
        assert request.state.principal is principal
        return {"name": principal.name, "role": principal.role, "token_id": principal.token_id}

    @app.post("/probe/operator")
    def probe_operator(principal: Operator) -> dict[str, Any]:
        return {"role": principal.role}

    app.state.station = Station(engine=engine, auth=auth)
    return app


@dataclass
class Api:
    client: TestClient
    engine: Engine
    auth: Authenticator
    plain: dict[str, str]  # caller -> plaintext token
    ids: dict[str, str]  # caller -> token id

    def call(self, method: str, path: str, token: str | None = None, **kwargs: Any) -> Any:
        headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
        return self.client.request(method, path, headers=headers, **kwargs)


@pytest.fixture
def api(engine: Engine) -> Iterator[Api]:
    """Tokens: admin, a second admin, operator, viewer, a revoked operator, and a ``target`` viewer to delete."""
    plain: dict[str, str] = {}
    ids: dict[str, str] = {}
    with engine.begin() as conn:
        for name, role in [
            ("admin", "admin"),
            ("admin2", "admin"),
            ("operator", "operator"),
            ("viewer", "viewer"),
            ("revoked", "operator"),
            ("target", "viewer"),
        ]:
            new = repo.create_token(conn, name, role)  # type: ignore[arg-type]
            plain[name], ids[name] = new.plaintext, new.record.id
        repo.revoke_token(conn, ids["revoked"])
    auth = Authenticator(engine)
    with TestClient(make_app(engine, auth)) as client:
        yield Api(client, engine, auth, plain, ids)


# --- the matrix: every tokens route x every kind of caller --------------------------

ROUTES = [
    ("GET", "/api/v1/tokens", None, 200),
    ("POST", "/api/v1/tokens", {"name": "new", "role": "viewer"}, 201),
    ("DELETE", "/api/v1/tokens/{target}", None, 204),
]
CALLERS = ["none", "malformed_basic", "malformed_empty", "unknown", "revoked", "viewer", "operator", "admin"]


def caller_headers(api: Api, caller: str) -> dict[str, str]:
    return {
        "none": {},
        "malformed_basic": {"Authorization": "Basic YWRtaW46YWRtaW4="},
        "malformed_empty": {"Authorization": "Bearer "},
        "unknown": {"Authorization": f"Bearer skr_{'0' * 16}_{'A' * 43}"},
        "revoked": {"Authorization": f"Bearer {api.plain['revoked']}"},
        "viewer": {"Authorization": f"Bearer {api.plain['viewer']}"},
        "operator": {"Authorization": f"Bearer {api.plain['operator']}"},
        "admin": {"Authorization": f"Bearer {api.plain['admin']}"},
    }[caller]


@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize(("method", "path", "body", "ok"), ROUTES, ids=[f"{m} {p}" for m, p, _, _ in ROUTES])
def test_tokens_routes_admit_admins_only(
    api: Api, method: str, path: str, body: dict[str, str] | None, ok: int, caller: str
) -> None:
    url = path.format(target=api.ids["target"])
    r = api.client.request(method, url, headers=caller_headers(api, caller), json=body)
    expected: dict[str, tuple[int, str | None, str | None]] = {
        "none": (401, "unauthorized", MISSING),
        "malformed_basic": (401, "unauthorized", MALFORMED),
        "malformed_empty": (401, "unauthorized", MALFORMED),
        "unknown": (401, "unauthorized", INVALID),
        "revoked": (401, "unauthorized", INVALID),
        "viewer": (403, "forbidden", f"role viewer may not {method} {url}; needs admin"),
        "operator": (403, "forbidden", f"role operator may not {method} {url}; needs admin"),
        "admin": (ok, None, None),
    }
    status, code, detail = expected[caller]
    assert r.status_code == status, r.text
    if code is not None:
        assert r.json() == {"detail": detail, "code": code}
    if status == 401:
        assert r.headers["WWW-Authenticate"] == "Bearer"
    else:
        assert "WWW-Authenticate" not in r.headers
    with api.engine.connect() as conn:
        target = repo.get_token(conn, api.ids["target"])
        names = [t.name for t in repo.list_tokens(conn)]
    assert target is not None
    assert (target.revoked_at is not None) is (caller == "admin" and method == "DELETE")  # refused calls change nothing
    assert ("new" in names) is (caller == "admin" and method == "POST")


@pytest.mark.parametrize(
    ("caller", "viewer_route", "operator_route"),
    [
        ("viewer", 200, 403),
        ("operator", 200, 200),
        ("admin", 200, 200),
        ("none", 401, 401),
        ("revoked", 401, 401),
    ],
)
def test_viewer_and_operator_dependencies(api: Api, caller: str, viewer_route: int, operator_route: int) -> None:
    headers = caller_headers(api, caller)
    r = api.client.get("/probe/viewer", headers=headers)
    assert r.status_code == viewer_route
    if r.status_code == 200:
        assert r.json() == {"name": caller, "role": caller, "token_id": api.ids[caller]}
    r = api.client.post("/probe/operator", headers=headers)
    assert r.status_code == operator_route
    if operator_route == 403:
        assert r.json() == {"detail": "role viewer may not POST /probe/operator; needs operator", "code": "forbidden"}


# --- the routes ----------------------------------------------------------------------


def test_list_shows_every_token_without_secrets(api: Api) -> None:
    r = api.call("GET", "/api/v1/tokens", api.plain["admin"])
    assert r.status_code == 200
    listed = r.json()
    assert [t["name"] for t in listed] == ["admin", "admin2", "operator", "viewer", "revoked", "target"]
    assert all(set(t) == TOKEN_FIELDS for t in listed)
    by_name = {t["name"]: t for t in listed}
    assert by_name["revoked"]["revoked_at"] is not None and by_name["viewer"]["revoked_at"] is None
    assert by_name["admin"]["last_used_at"] is not None  # it just authenticated this request
    assert by_name["viewer"]["last_used_at"] is None
    assert by_name["operator"] == {**by_name["operator"], "id": api.ids["operator"], "role": "operator"}
    for token in api.plain.values():
        parts = parse_token(token)  # a secret may itself contain "_": never split by hand
        assert parts is not None and parts.secret not in r.text
    assert "sha256$" not in r.text


def test_create_answers_the_plaintext_once_and_it_works(api: Api) -> None:
    r = api.call("POST", "/api/v1/tokens", api.plain["admin"], json={"name": "  ground crew  ", "role": "operator"})
    assert r.status_code == 201
    created = r.json()
    assert set(created) == TOKEN_FIELDS | {"token"}
    assert created["name"] == "ground crew" and created["role"] == "operator"
    assert created["revoked_at"] is None and created["last_used_at"] is None
    parts = parse_token(created["token"])
    assert parts is not None and parts.token_id == created["id"]

    assert api.call("POST", "/probe/operator", created["token"]).status_code == 200
    assert api.call("GET", "/api/v1/tokens", created["token"]).status_code == 403
    listed = api.call("GET", "/api/v1/tokens", api.plain["admin"])
    assert parts.secret not in listed.text
    assert {t["id"]: t["role"] for t in listed.json()}[created["id"]] == "operator"


@pytest.mark.parametrize(
    ("body", "detail_start"),
    [
        ({"name": "x", "role": "root"}, "body.role: Input should be 'viewer', 'operator' or 'admin'"),
        ({"name": "x", "role": "viewer", "scopes": ["*"]}, "body.scopes: Extra inputs are not permitted"),
        ({"name": "", "role": "viewer"}, "body.name: String should have at least 1 character"),
        ({"name": "   ", "role": "viewer"}, "body.name: String should have at least 1 character"),
        ({"name": "x" * 201, "role": "viewer"}, "body.name: String should have at most 200 characters"),
        ({"role": "viewer"}, "body.name: Field required"),
        ({"name": "x"}, "body.role: Field required"),
    ],
)
def test_bad_create_bodies_are_422(api: Api, body: dict[str, Any], detail_start: str) -> None:
    r = api.call("POST", "/api/v1/tokens", api.plain["admin"], json=body)
    assert r.status_code == 422
    assert r.json()["code"] == "invalid_body"
    assert r.json()["detail"].startswith(detail_start), r.json()["detail"]
    with api.engine.connect() as conn:
        assert len(repo.list_tokens(conn)) == 6


def test_revoked_token_is_refused_at_once(api: Api) -> None:
    assert api.call("GET", "/probe/viewer", api.plain["target"]).status_code == 200  # now cached
    r = api.call("DELETE", f"/api/v1/tokens/{api.ids['target']}", api.plain["admin"])
    assert (r.status_code, r.content) == (204, b"")
    r = api.call("GET", "/probe/viewer", api.plain["target"])
    assert r.status_code == 401 and r.json() == {"detail": INVALID, "code": "unauthorized"}


def test_delete_unknown_or_revoked_is_404(api: Api) -> None:
    r = api.call("DELETE", "/api/v1/tokens/nope", api.plain["admin"])
    assert r.status_code == 404 and r.json() == {"detail": "no token 'nope'", "code": "not_found"}
    r = api.call("DELETE", f"/api/v1/tokens/{api.ids['revoked']}", api.plain["admin"])
    assert r.status_code == 404
    assert r.json() == {"detail": f"token {api.ids['revoked']!r} is already revoked", "code": "not_found"}


def test_the_last_admin_cannot_be_revoked(api: Api) -> None:
    r = api.call("DELETE", f"/api/v1/tokens/{api.ids['admin2']}", api.plain["admin"])
    assert r.status_code == 204
    r = api.call("DELETE", f"/api/v1/tokens/{api.ids['admin']}", api.plain["admin"])  # itself, the last one
    assert r.status_code == 409
    assert r.json() == {
        "detail": f"token {api.ids['admin']!r} is the last active admin token; create another admin first",
        "code": "last_admin",
    }
    assert api.call("GET", "/api/v1/tokens", api.plain["admin"]).status_code == 200  # still valid


def test_an_admin_may_revoke_itself_when_another_admin_remains(api: Api) -> None:
    r = api.call("DELETE", f"/api/v1/tokens/{api.ids['admin']}", api.plain["admin"])
    assert r.status_code == 204
    assert api.call("GET", "/api/v1/tokens", api.plain["admin"]).status_code == 401
    assert api.call("GET", "/api/v1/tokens", api.plain["admin2"]).status_code == 200


def test_disabled_auth_admits_anyone_as_admin(engine: Engine) -> None:
    with TestClient(make_app(engine, Authenticator(engine, enabled=False))) as client:
        assert client.get("/api/v1/tokens").status_code == 200
        assert client.get("/api/v1/tokens", headers={"Authorization": "Basic x"}).status_code == 200
        assert client.get("/probe/viewer").json() == {"name": "anonymous", "role": "admin", "token_id": None}


def test_openapi_declares_the_bearer_scheme_and_error_bodies(api: Api) -> None:
    doc = api.client.get("/openapi.json").json()
    assert doc["components"]["securitySchemes"]["bearer"]["type"] == "http"
    assert doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    post = doc["paths"]["/api/v1/tokens"]["post"]
    assert post["security"] == [{"bearer": []}]
    error_ref = "#/components/schemas/ErrorBody"
    for status in ("401", "403", "422"):
        assert post["responses"][status]["content"]["application/json"]["schema"]["$ref"] == error_ref
    delete = doc["paths"]["/api/v1/tokens/{token_id}"]["delete"]
    assert {"204", "401", "403", "404", "409"} <= set(delete["responses"])
    assert doc["components"]["schemas"]["TokenCreate"]["examples"] == [{"name": "dashboard", "role": "viewer"}]
    assert doc["components"]["schemas"]["TokenCreate"]["additionalProperties"] is False


# --- bootstrap -----------------------------------------------------------------------


def tokens_in(engine: Engine) -> list[Any]:
    with engine.connect() as conn:
        return repo.list_tokens(conn)


def test_bootstrap_with_the_env_token_stores_it_once(engine: Engine) -> None:
    auth = Authenticator(engine)
    assert auth.bootstrap_admin(ENV_TOKEN) is None  # the operator knows it: nothing to print
    (row,) = tokens_in(engine)
    assert (row.name, row.role, row.revoked_at) == (ENV_ADMIN_NAME, "admin", None)
    assert row.id.startswith("static-")
    assert auth.authenticate(ENV_TOKEN) == Principal(name=ENV_ADMIN_NAME, role="admin", token_id=row.id)

    with TestClient(make_app(engine, auth)) as client:
        r = client.get("/api/v1/tokens", headers={"Authorization": f"Bearer {ENV_TOKEN}"})
        assert r.status_code == 200 and [t["id"] for t in r.json()] == [row.id]
        assert ENV_TOKEN not in r.text

    restarted = Authenticator(engine)  # a restart with the same environment
    assert restarted.bootstrap_admin(ENV_TOKEN) is None
    assert restarted.bootstrap_admin(None) is None  # an active admin exists
    assert [t.id for t in tokens_in(engine)] == [row.id]
    assert restarted.authenticate(ENV_TOKEN) is not None
    assert restarted.authenticate(ENV_TOKEN[:-1]) is None


def test_bootstrap_without_a_token_creates_one_to_print_once(engine: Engine) -> None:
    auth = Authenticator(engine)
    plaintext = auth.bootstrap_admin(None)
    assert plaintext is not None and parse_token(plaintext) is not None
    (row,) = tokens_in(engine)
    assert (row.name, row.role) == (BOOTSTRAP_ADMIN_NAME, "admin")
    assert auth.authenticate(plaintext) == Principal(name=BOOTSTRAP_ADMIN_NAME, role="admin", token_id=row.id)
    assert auth.bootstrap_admin(None) is None
    assert Authenticator(engine).bootstrap_admin(None) is None  # restart
    assert len(tokens_in(engine)) == 1


def test_bootstrap_creates_again_when_no_admin_is_active(engine: Engine) -> None:
    with engine.begin() as conn:
        old = repo.create_token(conn, "old admin", "admin")
        repo.create_token(conn, "dash", "viewer")
        repo.revoke_token(conn, old.record.id)
    plaintext = Authenticator(engine).bootstrap_admin(None)
    assert plaintext is not None
    assert [t.role for t in tokens_in(engine) if t.revoked_at is None] == ["viewer", "admin"]


def test_bootstrap_stores_the_env_token_next_to_other_admins(engine: Engine) -> None:
    generated = Authenticator(engine).bootstrap_admin(None)
    assert generated is not None
    auth = Authenticator(engine)
    assert auth.bootstrap_admin(ENV_TOKEN) is None  # set later: stored too
    assert [t.name for t in tokens_in(engine)] == [BOOTSTRAP_ADMIN_NAME, ENV_ADMIN_NAME]
    assert auth.authenticate(ENV_TOKEN) is not None and auth.authenticate(generated) is not None


def test_a_revoked_env_token_stays_revoked_across_restarts(engine: Engine) -> None:
    auth = Authenticator(engine)
    assert auth.bootstrap_admin(ENV_TOKEN) is None
    (env_row,) = tokens_in(engine)
    with engine.begin() as conn:
        repo.create_token(conn, "another admin", "admin")
    assert auth.revoke(env_row.id) is True
    restarted = Authenticator(engine)
    assert restarted.bootstrap_admin(ENV_TOKEN) is None
    assert len(tokens_in(engine)) == 2
    assert restarted.authenticate(ENV_TOKEN) is None


def test_the_env_token_as_the_only_admin_cannot_be_revoked(engine: Engine) -> None:
    auth = Authenticator(engine)
    auth.bootstrap_admin(ENV_TOKEN)
    (env_row,) = tokens_in(engine)
    with TestClient(make_app(engine, auth)) as client:
        r = client.delete(f"/api/v1/tokens/{env_row.id}", headers={"Authorization": f"Bearer {ENV_TOKEN}"})
    assert r.status_code == 409 and r.json()["code"] == "last_admin"


@pytest.mark.parametrize("bad", ["short-token", "has spaces in the admin token", "skr_looks-generated-0123"])
def test_bootstrap_refuses_an_unusable_env_token(engine: Engine, bad: str) -> None:
    with pytest.raises(ValueError, match="static token"):
        Authenticator(engine).bootstrap_admin(bad)
    assert tokens_in(engine) == []
