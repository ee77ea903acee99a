"""What the formation manager's operations answer (:mod:`server.formation.manager`), and the event-detail helpers.

* :class:`OperationResult` — the mission, a :class:`~server.fleet.commands.UavResult` per UAV
  commanded, the events emitted, the follow-up re-plan, and a :class:`Refusal` when commands
  went out and the operation did not do what was asked (a start no UAV took, a join the
  newcomer did not take): the caller judges success by it, never by looking for an event type.
* :class:`JoinError` (a ``ValueError``) — a UAV refused before any command went out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import ValidationError

from protocol import GcsEvent
from protocol.errors import one_line
from server.fleet.commands import UavResult
from server.formation.mission import Mission

__all__ = ["JoinError", "OperationResult", "Refusal", "plain", "reason_of", "results_detail", "why"]


class JoinError(ValueError):
    """A UAV that cannot join a mission; the message says why."""


@dataclass(frozen=True)
class Refusal:
    """Why an operation did not happen although commands went out: ``reason`` (one line) and the
    per-UAV results its failure event reported (``{}`` when that event carried none)."""

    reason: str
    results: dict[str, UavResult] = field(default_factory=dict)


@dataclass
class OperationResult:
    """What one operation did: the mission (None for a loss outside any mission), a result per
    UAV commanded, the events emitted, the follow-up re-plan if the operation caused one, and
    the :class:`Refusal` if it did not do what was asked."""

    mission: Mission | None
    results: dict[str, UavResult] = field(default_factory=dict)
    events: list[GcsEvent] = field(default_factory=list)
    replan: OperationResult | None = None
    refusal: Refusal | None = None

    def all_events(self) -> list[GcsEvent]:
        """This operation's events followed by those of its re-plan."""
        return [*self.events, *(self.replan.all_events() if self.replan else [])]


def plain(value: Any) -> Any:
    """``value`` with numpy scalars turned into Python numbers (the wire codec takes only those)."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def why(r: UavResult) -> str:
    """One line: the command and how it failed (``start no reply: ...``)."""
    return f"{r.op} {r.outcome.replace('_', ' ')}: {r.reason}" if r.reason else f"{r.op} {r.outcome}"


def results_detail(results: dict[str, UavResult]) -> dict[str, Any]:
    """``{"results": {uav_id: UavResult.as_detail()}}`` for an event's detail."""
    return {"results": {u: r.as_detail() for u, r in results.items()}}


def reason_of(e: ValueError) -> str:
    """One line naming what is invalid (pydantic's errors with their locations)."""
    if isinstance(e, ValidationError):
        return one_line(e, every=True)
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
