"""Events, API tokens and the UAV registry through server.store.repo, on SQLite and PostgreSQL."""

from __future__ import annotations

import math
import re
from datetime import UTC, datetime

import pytest
from sqlalchemy import Engine, select, text
from sqlalchemy.exc import StatementError

from server.store import repo
from server.store.errors import AlreadyExists, LastAdmin
from server.store.models import ApiToken
from server.store.records import UavSeen
from server.store.tokens import parse_token

# --- events ---------------------------------------------------------------------------


def test_events_are_listed_by_stamp_then_insertion(engine: Engine) -> None:
    stamps = [30, 10, 20, 10, 40]
    with engine.begin() as conn:
        made = [
            repo.append_event(conn, "uav.lost", mission_id="m-1", stamp_ns=s, detail={"i": i}, t_s=float(i))
            for i, s in enumerate(stamps)
        ]
        repo.append_event(conn, "mission.started", mission_id="m-2", stamp_ns=0)
        repo.append_event(conn, "server.started", stamp_ns=5)
    with engine.connect() as conn:
        got = repo.list_events(conn, "m-1")
        page = repo.list_events(conn, "m-1", limit=2, offset=2)
        unscoped = repo.list_events(conn, None)
    assert [e.detail["i"] for e in got] == [1, 3, 2, 0, 4]  # stamp order; equal stamps by id
    assert got == sorted(made, key=lambda e: (e.stamp_ns, e.id))
    assert [e.detail["i"] for e in page] == [2, 0]
    assert [e.type for e in unscoped] == ["server.started"]
    assert len({e.id for e in made}) == 5


def test_events_filtered_by_type_prefix_before_the_page_is_cut(engine: Engine) -> None:
    with engine.begin() as conn:
        for i in range(30):
            repo.append_event(conn, "uav.stale" if i % 3 else "alert.raised", mission_id="m-1", stamp_ns=i)
        repo.append_event(conn, "alert-raised", mission_id="m-1", stamp_ns=99)  # not of the "alert." prefix
        repo.append_event(conn, "audit.post", mission_id="m-1", stamp_ns=100)
        repo.append_event(conn, "audit.delete", stamp_ns=101)  # of no mission
        repo.append_event(conn, "audit_post", stamp_ns=102)
    with engine.connect() as conn:
        alerts = repo.list_events(conn, "m-1", type_prefix="alert.", limit=4)
        rest = repo.list_events(conn, "m-1", type_prefix="alert.", limit=100, offset=4)
        audit = repo.list_events_of_type(conn, "audit.")
        like = repo.list_events_of_type(conn, "audit_")
    assert [e.stamp_ns for e in alerts] == [0, 3, 6, 9]  # a full page of alerts, not 4 rows of which 2 match
    assert [e.stamp_ns for e in rest] == [12, 15, 18, 21, 24, 27]
    assert [(e.type, e.mission_id) for e in audit] == [("audit.post", "m-1"), ("audit.delete", None)]
    assert [e.type for e in like] == ["audit_post"]  # the prefix is literal, not a LIKE pattern


def test_append_events_stores_a_batch_in_order_with_the_ids_of_single_appends(engine: Engine) -> None:
    batch = [
        {"type": "uav.stale", "mission_id": "m-1", "detail": {"i": i}, "t_s": 0.5 * i, "stamp_ns": 100 + i % 3,
         "actor": "formation-manager"}
        for i in range(1200)
    ]  # fmt: skip
    with engine.begin() as conn:
        before = repo.append_event(conn, "server.started", stamp_ns=1)
        made = repo.append_events(conn, batch)
        after = repo.append_event(conn, "server.stopped", stamp_ns=2)
        assert repo.append_events(conn, []) == []
    assert [e.detail["i"] for e in made] == list(range(1200))  # ids in the given order
    assert [e.id for e in made] == list(range(before.id + 1, before.id + 1201))
    assert after.id == before.id + 1201
    with engine.connect() as conn:
        got = repo.list_events(conn, "m-1", limit=2000)
    assert sorted(got, key=lambda e: e.id) == made  # every field as returned
    assert [e.detail["i"] for e in got[:4]] == [0, 3, 6, 9]  # stamp order, equal stamps by id
    assert {(e.actor, e.type) for e in got} == {("formation-manager", "uav.stale")}


@pytest.mark.parametrize(
    ("bad", "match"),
    [({"type": "Bad Type"}, "event type"), ({"type": "uav.lost", "t_s": math.inf}, "t_s must be finite"),
     ({"type": "uav.lost", "detail": {"x": math.nan}}, "detail.x"),
     ({"type": "uav.lost", "mission_id": "no/slash"}, "mission id .* must not contain"),
     ({"type": "uav.lost", "stamp": 5}, "unknown event argument.*: stamp")],
)  # fmt: skip
def test_append_events_with_one_bad_event_stores_none(engine: Engine, bad: dict[str, object], match: str) -> None:
    good = {"type": "uav.active", "mission_id": "m-1", "stamp_ns": 5}
    with pytest.raises(ValueError, match=match), engine.begin() as conn:
        repo.append_events(conn, [good, good, bad, good])
    with engine.connect() as conn:
        assert repo.list_events(conn, "m-1") == [] and repo.list_events(conn, None) == []


def test_event_fields_round_trip(engine: Engine) -> None:
    detail = {"uav_id": "uav-3", "reason": "no state for 3 s", "gaps_rad": [1.5, 2.0], "nested": {"ok": True}}
    with engine.begin() as conn:
        made = repo.append_event(
            conn,
            "command.hold",
            mission_id="m-1",
            detail=detail,
            actor="operator:alice",
            result="ack",
            t_s=12.5,
            stamp_ns=1_765_000_000_123_456_789,
        )
    with engine.connect() as conn:
        (got,) = repo.list_events(conn, "m-1")
    assert got == made
    assert got.detail == detail
    assert (got.actor, got.result, got.t_s, got.stamp_ns) == ("operator:alice", "ack", 12.5, 1_765_000_000_123_456_789)
    assert got.created_at.tzinfo is UTC


def test_events_default_stamp_is_now(engine: Engine) -> None:
    before = datetime.now(UTC).timestamp() * 1e9
    with engine.begin() as conn:
        e = repo.append_event(conn, "server.started")
    assert before - 1e9 <= e.stamp_ns <= datetime.now(UTC).timestamp() * 1e9 + 1e9
    assert e.detail == {}


@pytest.mark.parametrize("bad", ["Mission.Started", "1abc", "", "a b", "x" * 65])
def test_bad_event_types_are_refused(engine: Engine, bad: str) -> None:
    with pytest.raises(ValueError, match="event type"), engine.begin() as conn:
        repo.append_event(conn, bad)


@pytest.mark.parametrize(
    ("detail", "where"), [({"x": math.nan}, "detail.x"), ({"a": [1.0, {"b": -math.inf}]}, r"detail.a\[1\].b")]
)
def test_non_finite_json_is_refused(engine: Engine, detail: dict[str, object], where: str) -> None:
    with pytest.raises(ValueError, match=f"{where} is .*finite"), engine.begin() as conn:
        repo.append_event(conn, "uav.lost", detail=detail)
    with engine.connect() as conn:
        assert repo.list_events(conn, None) == []


def test_engine_json_serialiser_refuses_nan_even_without_the_repo(engine: Engine) -> None:
    from server.store.models import Event

    with pytest.raises((StatementError, ValueError), match="not JSON compliant"), engine.begin() as conn:
        conn.execute(
            Event.__table__.insert().values(type="x", detail={"x": math.inf}, stamp_ns=1, created_at=datetime.now(UTC))
        )


# --- tokens ---------------------------------------------------------------------------


def test_token_verifies_with_its_role_only_when_exact(engine: Engine) -> None:
    with engine.begin() as conn:
        viewer = repo.create_token(conn, "dashboard", "viewer")
        admin = repo.create_token(conn, "ops", "admin")
    parts = parse_token(admin.plaintext)
    assert parts is not None
    flipped = parts.secret[:-1] + ("A" if parts.secret[-1] != "A" else "B")
    with engine.connect() as conn:
        assert repo.verify_token(conn, viewer.plaintext) == "viewer"
        assert repo.verify_token(conn, admin.plaintext) == "admin"
        assert repo.verify_token(conn, f"skr_{parts.token_id}_{flipped}") is None  # wrong secret
        assert repo.verify_token(conn, f"skr_{'0' * 16}_{parts.secret}") is None  # unknown id
        assert repo.verify_token(conn, admin.plaintext + "x") is None  # malformed
        assert repo.verify_token(conn, "") is None


def test_revoked_token_no_longer_verifies(engine: Engine) -> None:
    with engine.begin() as conn:
        tok = repo.create_token(conn, "ci", "operator")
        assert repo.revoke_token(conn, tok.record.id) is True
        assert repo.revoke_token(conn, tok.record.id) is False  # already revoked
        assert repo.revoke_token(conn, "0" * 16) is False
    with engine.connect() as conn:
        assert repo.verify_token(conn, tok.plaintext) is None
        (listed,) = repo.list_tokens(conn)
    assert listed.revoked_at is not None and listed.revoked_at.tzinfo is UTC


def test_plaintext_is_never_stored(engine: Engine) -> None:
    with engine.begin() as conn:
        tok = repo.create_token(conn, "dashboard", "viewer")
    parts = parse_token(tok.plaintext)
    assert parts is not None
    with engine.connect() as conn:
        row = conn.execute(select(ApiToken.__table__)).one()
        stored_hash = conn.execute(select(ApiToken.token_hash)).scalar_one()
    every_value = " ".join(str(v) for v in row)
    assert tok.plaintext not in every_value
    assert parts.secret not in every_value
    assert stored_hash != tok.plaintext and stored_hash != parts.secret
    assert stored_hash.startswith("sha256$")
    assert parts.token_id == tok.record.id  # the id is public by design
    assert tok.plaintext not in repr(tok)


def test_touch_records_last_use(engine: Engine) -> None:
    with engine.begin() as conn:
        tok = repo.create_token(conn, "dashboard", "viewer")
    with engine.begin() as conn:
        assert repo.verify_token(conn, tok.plaintext) == "viewer"
        assert repo.list_tokens(conn)[0].last_used_at is None
        assert repo.verify_token(conn, tok.plaintext, touch=True) == "viewer"
    with engine.connect() as conn:
        used = repo.list_tokens(conn)[0].last_used_at
    assert used is not None and used >= tok.record.created_at
    with engine.begin() as conn:
        assert repo.touch_token(conn, "f" * 16) is False


@pytest.mark.parametrize(("name", "role"), [("x", "root"), ("", "viewer"), ("  ", "admin")])
def test_bad_token_requests_are_refused(engine: Engine, name: str, role: str) -> None:
    with pytest.raises(ValueError), engine.begin() as conn:
        repo.create_token(conn, name, role)  # type: ignore[arg-type]


ENV_TOKEN = "operator-chosen-admin-token-0123456789"


def test_static_token_is_stored_hashed_under_a_random_id_and_looked_up(engine: Engine) -> None:
    with engine.begin() as conn:
        generated = repo.create_token(conn, "ops", "viewer")
        static = repo.create_static_token(conn, ENV_TOKEN, "SKYRING_ADMIN_TOKEN", "admin")
    assert re.fullmatch(r"static-[0-9a-f]{16}", static.id)
    with engine.connect() as conn:
        stored = conn.execute(select(ApiToken.token_hash).where(ApiToken.id == static.id)).scalar_one()
        every_value = " ".join(str(v) for row in conn.execute(select(ApiToken.__table__)) for v in row)
        assert ENV_TOKEN not in every_value and stored.startswith("sha256$")
        assert repo.lookup_token(conn, ENV_TOKEN) == static
        assert repo.verify_token(conn, ENV_TOKEN) == "admin"
        assert repo.lookup_token(conn, generated.plaintext) == generated.record
        assert repo.lookup_token(conn, ENV_TOKEN[:-1] + "X") is None
        assert repo.lookup_token(conn, ENV_TOKEN + " ") is None
        assert repo.lookup_token(conn, "short") is None
        assert repo.find_static_token(conn, ENV_TOKEN) == static
        assert repo.find_static_token(conn, generated.plaintext) is None
        assert repo.get_token(conn, static.id) == static
        assert repo.get_token(conn, "static-0000000000000000") is None


def test_static_token_is_stored_once_and_stays_revoked(engine: Engine) -> None:
    with engine.begin() as conn:
        static = repo.create_static_token(conn, ENV_TOKEN, "env", "admin")
    with pytest.raises(AlreadyExists), engine.begin() as conn:
        repo.create_static_token(conn, ENV_TOKEN, "env again", "admin")
    with engine.begin() as conn:
        assert repo.revoke_token(conn, static.id) is True
    with pytest.raises(AlreadyExists), engine.begin() as conn:
        repo.create_static_token(conn, ENV_TOKEN, "env again", "admin")  # a revoked one counts
    with engine.begin() as conn:
        assert repo.lookup_token(conn, ENV_TOKEN, touch=True) is None
        found = repo.find_static_token(conn, ENV_TOKEN)
        assert found is not None and found.revoked_at is not None
        (row,) = repo.list_tokens(conn)
    assert row.last_used_at is None


@pytest.mark.parametrize(
    ("token", "name", "role"),
    [
        ("x" * 15, "env", "admin"),
        ("skr_" + "x" * 20, "env", "admin"),
        (ENV_TOKEN, " ", "admin"),
        (ENV_TOKEN, "env", "root"),
    ],
)
def test_bad_static_tokens_are_refused(engine: Engine, token: str, name: str, role: str) -> None:
    with pytest.raises(ValueError), engine.begin() as conn:
        repo.create_static_token(conn, token, name, role)  # type: ignore[arg-type]
    with engine.connect() as conn:
        assert repo.list_tokens(conn) == []


def test_lookup_touches_and_returns_the_record(engine: Engine) -> None:
    with engine.begin() as conn:
        tok = repo.create_token(conn, "dashboard", "operator")
        static = repo.create_static_token(conn, ENV_TOKEN, "env", "admin")
    with engine.begin() as conn:
        assert repo.lookup_token(conn, tok.plaintext, touch=True) == tok.record
        assert repo.lookup_token(conn, ENV_TOKEN, touch=True) == static
    with engine.connect() as conn:
        assert all(r.last_used_at is not None for r in repo.list_tokens(conn))


def test_the_last_active_admin_is_kept_only_when_asked(engine: Engine) -> None:
    with engine.begin() as conn:
        first = repo.create_token(conn, "a1", "admin")
        second = repo.create_static_token(conn, ENV_TOKEN, "a2", "admin")
        viewer = repo.create_token(conn, "v", "viewer")
        assert repo.count_active_admins(conn) == 2
        assert repo.revoke_token(conn, viewer.record.id, keep_last_admin=True) is True
        assert repo.revoke_token(conn, first.record.id, keep_last_admin=True) is True
        assert repo.count_active_admins(conn) == 1
    with pytest.raises(LastAdmin, match="last active admin"), engine.begin() as conn:
        repo.revoke_token(conn, second.id, keep_last_admin=True)
    with engine.begin() as conn:
        assert repo.count_active_admins(conn) == 1
        assert repo.revoke_token(conn, "0" * 16, keep_last_admin=True) is False  # unknown: not an error
        assert repo.revoke_token(conn, second.id) is True  # without the flag: the old behaviour
        assert repo.count_active_admins(conn) == 0


# --- uavs -----------------------------------------------------------------------------


def test_upsert_inserts_then_advances_and_never_rewinds(engine: Engine) -> None:
    with engine.begin() as conn:
        assert repo.upsert_uavs(conn, [UavSeen("uav-1", 1_000, "idle"), UavSeen("uav-2", 1_500, "idle")]) == 2
    with engine.begin() as conn:
        repo.upsert_uavs(conn, [UavSeen("uav-1", 2_000, "tracking", "m-1")])
        repo.upsert_uavs(conn, [UavSeen("uav-1", 1_200, "hold", None)])  # older: ignored
    with engine.connect() as conn:
        one = repo.get_uav(conn, "uav-1")
        assert repo.get_uav(conn, "uav-9") is None
        assert [u.id for u in repo.list_uavs(conn)] == ["uav-1", "uav-2"]
        assert [u.id for u in repo.list_uavs(conn, mission_id="m-1")] == ["uav-1"]
    assert one is not None
    assert (one.first_seen_ns, one.last_seen_ns, one.last_mode, one.mission_id) == (1_000, 2_000, "tracking", "m-1")


def test_upsert_folds_repeated_uavs_in_one_call(engine: Engine) -> None:
    seen = [UavSeen("uav-1", t, "tracking" if t == 700 else "assigned", "m-1") for t in (500, 700, 300, 600)]
    with engine.begin() as conn:
        assert repo.upsert_uavs(conn, seen) == 1
        assert repo.upsert_uavs(conn, []) == 0
    with engine.connect() as conn:
        got = repo.get_uav(conn, "uav-1")
        n = conn.execute(text("SELECT count(*) FROM uavs")).scalar_one()
    assert got is not None and (got.first_seen_ns, got.last_seen_ns, got.last_mode) == (300, 700, "tracking")
    assert n == 1


def test_upsert_refuses_bad_ids(engine: Engine) -> None:
    with pytest.raises(ValueError, match="uav id"), engine.begin() as conn:
        repo.upsert_uavs(conn, [UavSeen("UAV 1", 1, "idle")])
