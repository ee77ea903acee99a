"""``GET /api/v1/audit``: the audit trail of every write, admin only (issue "Ground station", Auth).

A mission's writes are also among its events (``GET /missions/{id}/events?type=audit.``); this
route adds the writes of no mission — token management, commands to UAVs outside a mission,
refused or malformed creates — and pages through all of them oldest first.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict

from server.api.auth import Admin
from server.api.deps import EventsDep
from server.api.errors import ERROR_RESPONSES
from server.api.routes.missions import MAX_OFFSET
from server.api.schemas import EventOut
from server.store import repo

__all__ = ["AuditOut", "router"]

router = APIRouter(
    prefix="/api/v1/audit",
    tags=["audit"],
    responses={401: ERROR_RESPONSES[401], 403: ERROR_RESPONSES[403], 422: ERROR_RESPONSES[422]},
)


class AuditOut(BaseModel):
    """A page of ``audit.*`` events, oldest first."""

    events: list[EventOut]
    count: int

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "count": 1,
                    "events": [
                        {
                            "id": 42,
                            "mission_id": None,
                            "type": "audit.post",
                            "detail": {
                                "method": "POST",
                                "path": "/api/v1/tokens",
                                "route": "/api/v1/tokens",
                                "status": 201,
                                "role": "admin",
                                "actor_token_id": "5e0c1a9d2b7f4e36",
                                "name": "dashboard",
                                "new_role": "viewer",
                                "new_token_id": "9a1f3c7e0b2d4a58",
                            },
                            "actor": "ops admin",
                            "result": "ok",
                            "t_s": None,
                            "stamp_ns": 1765700000000000000,
                            "created_at": "2026-12-14T08:13:20.000000+00:00",
                        }
                    ],
                }
            ]
        }
    )


@router.get("", response_model=AuditOut, summary="Every audited write (who, what, when, result), oldest first")
def get_audit(
    events_log: EventsDep,
    principal: Admin,
    limit: Annotated[int, Query(ge=1, le=repo.MAX_PAGE)] = 1000,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> AuditOut:
    events = events_log.of_type("audit.", limit=limit, offset=offset)
    return AuditOut(events=events, count=len(events))
