"""Live mission metrics: one :class:`~server.live.monitor.MissionMonitor` per running mission (DESIGN §1 telemetry).

:class:`LiveMetrics` is updated by the manager thread's tick (:meth:`~LiveMetrics.update`): for
each running mission it feeds the monitor the newest state and link of each UAV of the
formation, emits the monitor's alerts as manager events (stored and fanned out like the
others), publishes the metrics to the mission's WebSocket subscribers and keeps them in
:attr:`~LiveMetrics.latest` for ``GET /missions/{id}/metrics``.

With ``targets`` (:class:`~server.live.targets.TargetTracks`) each mission's metrics also hold
``target``: the newest *measured* state of the mission's target beside the spec's nominal track
(None until the target is heard). A re-planned mission (new version or formation size) keeps its
monitor, told the new plan and the links as they were.

A tick updates the running missions' monitors in turn until it has covered ``uavs_per_tick`` UAVs
(at least one mission): missions with no metrics yet or re-planned since their last update first,
within the same budget, then the others round-robin. With a small fleet that is every mission every
tick, as before; with 2000 UAVs in 10 missions of 200 and the default 500, two missions a tick, each
every 5th tick. The monitors were half of the manager thread's time at 2000 UAVs (py-spy,
``bench/control.py``, 2026-12-18), where a tick must stay short (issue 16). A mission not updated in
a tick keeps its last metrics (their ``t_s`` says when).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager
from server.formation.mission import Mission
from server.live.monitor import MissionMonitor
from server.live.targets import TargetTracks

__all__ = ["LiveMetrics"]


class LiveMetrics:
    """Monitors of the running missions (module docstring). ``publish``: the hub's ``publish_metrics``;
    ``separation_*_m``: the separation an alert is raised below (m); ``uavs_per_tick``: the UAVs whose
    missions one :meth:`update` covers at most (module docstring; >= 1)."""

    def __init__(
        self,
        manager: FormationManager,
        registry: FleetRegistry,
        *,
        separation_horizontal_m: float,
        separation_vertical_m: float,
        publish: Callable[[str, Mapping[str, Any]], None] | None = None,
        targets: TargetTracks | None = None,
        uavs_per_tick: int = 500,
    ) -> None:
        if uavs_per_tick < 1:
            raise ValueError(f"uavs_per_tick must be >= 1, got {uavs_per_tick}")
        self.uavs_per_tick = uavs_per_tick
        self.manager = manager
        self.registry = registry
        self.separation_horizontal_m = separation_horizontal_m
        self.separation_vertical_m = separation_vertical_m
        self._publish = publish
        self._targets = targets
        self._monitors: dict[str, tuple[int, int, MissionMonitor]] = {}
        self.latest: dict[str, dict[str, Any]] = {}
        """The latest metrics per running mission, as of its last update (module docstring)."""
        self._turn = 0
        """Where the round-robin over the running missions goes on at the next :meth:`update`."""

    def __len__(self) -> int:
        """Missions monitored."""
        return len(self._monitors)

    def of(self, mission_id: str) -> dict[str, Any] | None:
        """The latest metrics of a running mission, or None."""
        return self.latest.get(mission_id)

    def update(self, now_ns: int) -> None:
        """One step of the running missions' monitors whose turn it is at wall ``now_ns`` (UNIX ns;
        manager thread; module docstring)."""
        running = [m for m in self.manager.missions() if m.state == "running" and m.slot_ids]
        metrics: dict[str, dict[str, Any]] = {}
        for m in self._due(running):
            metrics[m.id] = self._update_one(m, now_ns)
        for m in running:  # the others keep their last metrics
            if m.id not in metrics and m.id in self.latest:
                metrics[m.id] = self.latest[m.id]
        for gone in set(self._monitors) - {m.id for m in running}:
            del self._monitors[gone]
        self.latest = metrics

    def _due(self, running: list[Mission]) -> list[Mission]:
        """The missions this update covers: those never updated or re-planned since, then the others
        from where the last update stopped, until ``uavs_per_tick`` UAVs (at least one mission)."""
        urgent: list[Mission] = []
        rest: list[Mission] = []
        for m in running:
            (rest if self._monitor_current(m) and m.id in self.latest else urgent).append(m)
        if rest:
            k = self._turn % len(rest)
            rest = rest[k:] + rest[:k]
        due: list[Mission] = []
        budget = self.uavs_per_tick
        for m in urgent + rest:
            if due and budget < len(m.slot_ids):
                break
            due.append(m)
            budget -= len(m.slot_ids)
        self._turn += len(due) - min(len(due), len(urgent))
        return due

    def _monitor_current(self, m: Mission) -> bool:
        """Whether ``m`` has a monitor told of its current plan (version and formation size)."""
        entry = self._monitors.get(m.id)
        return entry is not None and entry[0] == m.version and entry[1] == len(m.slot_ids)

    def _update_one(self, m: Mission, now_ns: int) -> dict[str, Any]:
        """One step of ``m``'s monitor (made, or told of a re-plan, first); its metrics, published."""
        entry = self._monitors.get(m.id)
        if entry is None or not self._monitor_current(m):
            if entry is None:
                monitor = MissionMonitor(
                    m.spec,
                    m.slot_ids,
                    m.plans,
                    mission_id=m.id,
                    separation_horizontal_m=self.separation_horizontal_m,
                    separation_vertical_m=self.separation_vertical_m,
                )
            else:
                monitor = entry[2]
                was = {u: rec.link for u in monitor.slot_ids if (rec := self.registry.get(u)) is not None}
                monitor.replan(m.spec, m.slot_ids, m.plans, links=was)
            self._monitors[m.id] = entry = (m.version, len(m.slot_ids), monitor)
        monitor = entry[2]
        states = {}
        links = {}
        quarantined = {}
        for u in m.slot_ids:
            rec = self.registry.get(u)
            if rec is None:
                continue
            links[u] = rec.link
            quarantined[u] = (rec.implausible, rec.quarantined, rec.quarantine_kind)
            if rec.last_state is not None:
                states[u] = rec.last_state
        update = monitor.update(states, links, m.mission_time_s(now_ns), quarantined)
        for type_, detail in update.events:
            self.manager.emit(type_, m, detail)
        payload = {"mission_id": m.id, "state": m.state, "version": m.version, **update.metrics}
        if self._targets is not None:
            payload["target"] = self._targets.measured(m.target_id, m.spec)
        if self._publish is not None:
            self._publish(m.id, payload)
        return payload
