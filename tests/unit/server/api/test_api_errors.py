"""The one place where a service's refusal becomes an API error (server.api.errors.SERVICE_ERRORS, DESIGN §5)."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.api.errors import SERVICE_ERRORS, from_service_error, install_error_handlers
from server.fleet.commands import UavResult
from server.services import errors as se

NO_REPLY = UavResult("uav-1", "assign", "no_reply", "timeout", "c-1", 3)


def test_every_service_error_has_one_api_status_and_code() -> None:
    refusals = {getattr(se, n) for n in se.__all__} - {se.ServiceError, se.translated}
    assert refusals == set(SERVICE_ERRORS)
    err = from_service_error(se.StartFailed("m-1", "no UAV acked its assignment", {"uav-1": NO_REPLY}))
    assert (err.status, err.code, err.detail) == (
        409, "start_failed", "mission 'm-1' did not start: no UAV acked its assignment"
    )  # fmt: skip
    assert err.extra == {"results": {"uav-1": NO_REPLY.as_detail()}}
    assert (from_service_error(se.CommandNoReply(NO_REPLY)).status, from_service_error(se.Unavailable("x")).code) == (
        504, "unavailable"
    )  # fmt: skip


def test_a_refusal_raised_in_a_route_answers_the_error_shape() -> None:
    class Unlisted(se.ServiceError):
        """A refusal nobody gave a status: a 500 that shows nothing of it."""

    app = FastAPI()
    install_error_handlers(app)

    @app.get("/join")
    def join() -> None:
        raise se.JoinFailed("m-1", "uav-5", "start refused: no fuel", {})

    @app.get("/unlisted")
    def unlisted() -> None:
        raise Unlisted("secret detail")

    client = TestClient(app)
    r = client.get("/join")
    assert r.status_code == 409
    assert r.json() == {"detail": "uav-5 did not join mission 'm-1': start refused: no fuel", "code": "join_failed",
                        "results": {}}  # fmt: skip
    r = client.get("/unlisted")
    assert (r.status_code, r.json()) == (500, {"detail": "internal error (logged on the server)", "code": "internal"})


def test_mission_not_found_is_one_class_with_one_404_body() -> None:
    from server.formation.mission import MissionNotFound as ManagedMissionNotFound
    from server.store.errors import MissionNotFound as StoredMissionNotFound

    assert se.MissionNotFound is StoredMissionNotFound is ManagedMissionNotFound
    assert se.translated(err := se.MissionNotFound("m-1")) is err and isinstance(err, LookupError)
    assert str(se.MissionNotFound("Bad!", reason="mission id must match ...")) == (
        "no mission 'Bad!': mission id must match ..."
    )
    app = FastAPI()
    install_error_handlers(app)

    @app.get("/missions/{mission_id}")
    def get(mission_id: str) -> None:
        raise se.MissionNotFound(mission_id)  # as the manager and the store raise it

    r = TestClient(app).get("/missions/m-nope")
    assert (r.status_code, r.content) == (404, b'{"detail":"no mission \'m-nope\'","code":"not_found"}')
