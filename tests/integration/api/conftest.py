"""A real ground station in-process (FastAPI app + lifespan: embedded Zenoh router on a free
loopback port, real SQLite file or PostgreSQL schema) and a scripted fleet on real Zenoh.

The scripted fleet (:class:`ScriptedFleet`) answers commands on ``{prefix}/uav/{id}/cmd`` with
acks or refusals and publishes states, like an agent would on the wire (docs/wire.md), so the
API can be driven through every mission state without simulating flight. The full system with
real agent processes is tested under tests/integration/system/.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh
from fastapi.testclient import TestClient

from protocol import ENCODING, Command, CommandReply, Keys, UavState, decode, encode
from protocol.zenoh_config import build_config, free_loopback_port
from server.app import create_app
from server.settings import load_settings
from server.store.scratch import DEFAULT_ADMIN_URL, create_schema, postgres_unavailable, scratch_database
from tests.waiting import wait_until as wait_until

ADMIN_TOKEN = "skyring-test-admin-0123456789abcdef"
_schemas = itertools.count()


@dataclass
class ScriptedFleet:
    """UAV command queryables and state publishers on one Zenoh peer session."""

    session: zenoh.Session
    keys: Keys
    refuse: dict[tuple[str, str], str] = field(default_factory=dict)
    """(uav_id, op) -> refusal reason; every other command is acked."""
    received: list[Command] = field(default_factory=list)
    modes: dict[str, str] = field(default_factory=dict)
    _queryables: list[Any] = field(default_factory=list)
    _seq: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, uav_id: str) -> None:
        def on_query(query: zenoh.Query, uav_id: str = uav_id) -> None:
            assert query.payload is not None
            cmd = decode(query.payload.to_bytes(), Command)
            with self._lock:
                self.received.append(cmd)
                why = self.refuse.get((uav_id, cmd.op), "")
                if not why:
                    self.modes[uav_id] = {"assign": "assigned", "start": "tracking", "hold": "hold",
                                          "resume": "tracking", "return": "return", "release": "released",
                                          "abort": "idle"}[cmd.op]  # fmt: skip
                mode = self.modes.get(uav_id, "idle")
            reply = CommandReply(
                command_id=cmd.command_id, uav_id=uav_id, ok=not why, reason=why, stamp_ns=time.time_ns(), t_s=0.0,
                mode=mode,  # type: ignore[arg-type]
            )  # fmt: skip
            query.reply(query.key_expr, encode(reply), encoding=ENCODING)

        self._queryables.append(self.session.declare_queryable(self.keys.uav_cmd(uav_id), on_query))
        self.modes[uav_id] = "idle"

    def publish(self, uav_id: str, x_m: float, y_m: float, **fields: Any) -> UavState:
        seq = self._seq.get(uav_id, 0)
        self._seq[uav_id] = seq + 1
        base: dict[str, Any] = {
            "t_s": 0.0, "z_m": 120.0, "heading_rad": 0.0, "airspeed_mps": 20.0, "turn_rate_radps": 0.0,
            "vx_mps": 20.0, "vy_mps": 0.0, "mode": self.modes.get(uav_id, "idle"),
        }  # fmt: skip
        st = UavState(uav_id=uav_id, seq=seq, stamp_ns=time.time_ns(), x_m=x_m, y_m=y_m, **{**base, **fields})
        self.session.put(self.keys.uav_state(uav_id), encode(st), encoding=ENCODING)
        return st

    def ops(self, uav_id: str | None = None) -> list[str]:
        with self._lock:
            return [c.op for c in self.received if uav_id is None or c.command_id]


@dataclass
class Station:
    """A running app, its HTTP client, tokens by role and the router endpoint."""

    client: TestClient
    endpoint: str
    tokens: dict[str, str]
    database_url: str

    def auth(self, role: str | None) -> dict[str, str]:
        return {} if role is None else {"Authorization": f"Bearer {self.tokens[role]}"}

    def call(self, method: str, path: str, role: str | None = "admin", **kw: Any) -> Any:
        return self.client.request(method, path, headers=self.auth(role), **kw)


def open_station(database_url: str, **settings_: Any) -> Iterator[Station]:
    settings_.setdefault("fleet_admit_tokenless", True)  # the scripted fleet declares no liveliness tokens
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = load_settings(
        database_url=database_url, zenoh_listen=[endpoint], admin_token=ADMIN_TOKEN, command_timeout_s=0.5,
        command_attempts=2, **settings_,
    )  # fmt: skip
    app = create_app(settings)
    with TestClient(app) as client:
        tokens = {"admin": ADMIN_TOKEN}
        for role in ("viewer", "operator"):
            r = client.post(
                "/api/v1/tokens",
                json={"name": f"test {role}", "role": role},
                headers={"Authorization": f"Bearer {ADMIN_TOKEN}"},
            )
            assert r.status_code == 201, r.text
            tokens[role] = r.json()["token"]
        assert wait_until(lambda: client.get("/readyz").status_code == 200, 15), client.get("/readyz").text
        yield Station(client, endpoint, tokens, database_url)


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    """One ground station per test module, on a SQLite file."""
    path: Path = tmp_path_factory.mktemp("station") / "skyring.db"
    yield from open_station(f"sqlite:///{path}")


@pytest.fixture(params=["sqlite", "postgresql"])
def any_station(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Station]:
    """A ground station per test on SQLite or on a fresh PostgreSQL schema."""
    if request.param == "sqlite":
        yield from open_station(f"sqlite:///{tmp_path / 'skyring.db'}")
        return
    import os

    admin_url = os.environ.get("SKYRING_TEST_POSTGRES_URL", DEFAULT_ADMIN_URL)
    reason = postgres_unavailable(admin_url)
    if reason is not None:
        if os.environ.get("SKYRING_REQUIRE_POSTGRES") == "1":
            pytest.fail(f"SKYRING_REQUIRE_POSTGRES=1 but PostgreSQL is unreachable: {reason}")
        pytest.skip(f"PostgreSQL unreachable: {reason}")
    with scratch_database(admin_url) as url:
        yield from open_station(create_schema(url, f"api{next(_schemas)}"))


def fly(station: Station, fleet: ScriptedFleet, spec: dict[str, Any]) -> None:
    """Scripted UAVs for the spec's ids that answer commands and report their spec positions,
    until the station calls every one of them active."""
    for u in spec["uavs"]:
        fleet.add(u["id"])

    def seen() -> bool:
        for u in spec["uavs"]:
            fleet.publish(u["id"], *u["position_m"])
        got = station.call("GET", "/api/v1/uavs", "viewer").json()["uavs"]
        return {u["id"] for u in spec["uavs"]} <= {g["uav_id"] for g in got if g["link"] == "active"}

    assert wait_until(seen, 10, 0.2)


@pytest.fixture
def fleet(station: Station) -> Iterator[ScriptedFleet]:
    yield from _fleet(station)


def _fleet(station: Station) -> Iterator[ScriptedFleet]:
    session = zenoh.open(build_config(mode="peer", connect=[station.endpoint]))
    f = ScriptedFleet(session, Keys("skyring"))
    try:
        yield f
    finally:
        for q in f._queryables:
            q.undeclare()
        session.close()  # type: ignore[no-untyped-call]


@pytest.fixture
def any_fleet(any_station: Station) -> Iterator[ScriptedFleet]:
    yield from _fleet(any_station)
