"""One step of the ground station's fleet watch (DESIGN §1: watches liveness, re-plans when a UAV is lost).

:meth:`FleetSupervisor.step` is synchronous and called periodically by whoever owns timing
(a test loop, or later the app's asyncio task through a worker thread):

1. drain the :class:`~server.fleet.inbox.BusInbox` (samples handed over from Zenoh's threads) into
   the :class:`~server.fleet.registry.FleetRegistry`;
2. ``registry.update(now)``: link transitions;
3. a UAV seen for the first time is a ``uav.discovered`` event, a change to ``stale`` or
   back to ``active`` is ``uav.stale`` / ``uav.active``; the changes to ``lost`` of one update go
   together to :meth:`FormationManager.loss_ops <server.formation.manager.FormationManager.loss_ops>`:
   ``uav.lost`` at once for each UAV in no formation, and one operation per mission that flies any
   of them (``uav.lost`` for each, one re-plan). With ``run_op`` (the station's
   :meth:`OpRunner.run <server.formation.ops.OpRunner.run>`) those are handed over by mission id
   and the step does not wait for their commands (their results are not in the report); without
   it they run inline (tests);
4. :meth:`FormationManager.poll <server.formation.manager.FormationManager.poll>`: ring gap refreshes
   that became due (:mod:`server.formation.regap`).

A lost UAV that comes back is not put back into its formation automatically: that is a
``join`` (an operator's or a policy's decision).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from protocol import GcsEvent
from server.fleet.inbox import BusInbox
from server.formation.manager import FormationManager, OperationResult
from server.formation.mission import Mission
from server.formation.ops import Op

RunOp = Callable[[str, Op[OperationResult]], Any]
"""Hands an operation over under a key (:meth:`server.formation.ops.OpRunner.run`)."""

__all__ = ["FleetSupervisor", "StepReport"]


@dataclass
class StepReport:
    """What one step did: events emitted (in order) and the loss handling results."""

    events: list[GcsEvent] = field(default_factory=list)
    losses: list[OperationResult] = field(default_factory=list)
    refreshes: list[OperationResult] = field(default_factory=list)
    """Ring gap refreshes sent (server.formation.regap)."""


class FleetSupervisor:
    """Drains the inbox, updates link states, emits link events, hands losses to the manager."""

    def __init__(self, manager: FormationManager, inbox: BusInbox, *, run_op: RunOp | None = None) -> None:
        self.manager = manager
        self.inbox = inbox
        self.run_op = run_op

    def step(self, now_mono_s: float | None = None) -> StepReport:
        """One pass (module docstring); ``now_mono_s`` defaults to the registry's clock."""
        registry = self.manager.registry
        self.inbox.drain_into(registry)
        report = StepReport()
        flying: dict[str, list[Mission]] | None = None  # built once, when a link changes (a re-plan rebuilds it)
        lost: dict[str, str] = {}
        for t in registry.update(now_mono_s):
            if t.new == "lost":
                lost[t.uav_id] = t.reason  # together below: one re-plan per mission
                continue
            kind = "discovered" if t.old is None else t.new
            detail = {"uav_id": t.uav_id, "link": t.new, "previous": t.old, "reason": t.reason}
            if flying is None:
                flying = self.manager.running_by_uav()
            flown = flying.get(t.uav_id, [])
            report.events.append(self.manager.emit(f"uav.{kind}", flown[0] if flown else None, detail))
        if lost:
            idle, ops = self.manager.loss_ops(lost)
            if self.run_op is not None:
                for mission_id, op in ops.items():
                    self.run_op(mission_id, op)
                results = idle
            else:
                results = [self.manager.inline(op) for op in ops.values()] + idle
            for result in results:
                report.losses.append(result)
                report.events.extend(result.all_events())
        report.refreshes = self.manager.poll(now_mono_s)
        for result in report.refreshes:
            report.events.extend(result.events)
        return report
