"""Missions between the formation manager and the store (DESIGN §6; persisted lifecycle, restart recovery).

The manager keeps :class:`~server.formation.mission.Mission` objects in memory; :class:`MissionPersister`
writes each one that changed since it was last written (``missions`` row: state, spec flown
now, clock; ``mission_uavs``: the plans in slot order with ``active``) and reads them all back
after a restart. The store's optimistic ``version`` is tracked per mission, so a write made by
someone else in between is noticed (VersionConflict) instead of being overwritten silently;
the persister then re-reads the version and writes again (the manager is the only writer of
a mission's runtime state).

What is not persisted: ``Mission.removed`` (the reasons live in the events) and the plan
version (recovered missions continue from the store's version, which is monotone too).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

from sqlalchemy import Engine

from server.formation.mission import Mission
from server.store import MissionRecord, MissionUavRecord, VersionConflict, repo, writes
from sim_core.formation import SlotPlan

__all__ = ["MissionPersister", "mission_from_records"]

log = logging.getLogger("skyring.server.persist")


@dataclass(frozen=True)
class _Written:
    state: str
    version: int
    updated_ns: int
    active: frozenset[str]


class MissionPersister:
    """Writes changed missions to the store and loads them back (module docstring)."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._store_versions: dict[str, int] = {}
        self._written: dict[str, _Written] = {}

    def create(self, m: Mission) -> MissionRecord:
        """Store a new draft mission (its id, spec, target and time scale)."""
        with writes(self.engine).begin() as conn:
            rec = repo.create_mission(conn, m.spec, mission_id=m.id, target_id=m.target_id, time_scale=m.time_scale)
        self._store_versions[m.id] = rec.version
        self._written[m.id] = self._signature(m)
        return rec

    def delete(self, mission_id: str) -> None:
        """Delete a mission row (its telemetry and events stay)."""
        with writes(self.engine).begin() as conn:
            repo.delete_mission(conn, mission_id)
        self._store_versions.pop(mission_id, None)
        self._written.pop(mission_id, None)

    def sync(self, missions: Iterable[Mission]) -> list[str]:
        """Write every mission that changed since its last write; the ids written."""
        out = []
        for m in missions:
            sig = self._signature(m)
            if self._written.get(m.id) == sig:
                continue
            self._write(m)
            self._written[m.id] = sig
            out.append(m.id)
        return out

    def _write(self, m: Mission) -> None:
        rows = [
            MissionUavRecord(
                uav_id=p.uav_id,
                slot=p.slot,
                neighbour_ids=tuple(p.neighbour_ids),
                spacing_rad=p.spacing_rad,
                gap_prev_rad=p.gap_prev_rad,
                gap_next_rad=p.gap_next_rad,
                active=p.uav_id in m.active,
            )
            for p in m.plans
        ]
        for attempt in (1, 2):
            expected = self._store_versions.get(m.id)
            try:
                with writes(self.engine).begin() as conn:
                    if expected is None:
                        current = repo.get_mission(conn, m.id)
                        if current is None:
                            current = repo.create_mission(
                                conn, m.spec, mission_id=m.id, target_id=m.target_id, time_scale=m.time_scale
                            )
                        expected = current.version
                    rec = repo.update_mission_state(
                        conn,
                        m.id,
                        m.state,
                        expected_version=expected,
                        t0_ns=m.t0_ns,
                        time_scale=m.time_scale,
                        spec=m.spec,
                    )
                    repo.replace_mission_uavs(conn, m.id, rows)
                self._store_versions[m.id] = rec.version
                return
            except VersionConflict as e:
                log.warning("mission %s changed in the store behind the manager (%s); writing again", m.id, e)
                self._store_versions.pop(m.id, None)
                if attempt == 2:
                    raise

    @staticmethod
    def _signature(m: Mission) -> _Written:
        return _Written(m.state, m.version, m.updated_ns, frozenset(m.active))

    def load_all(self) -> list[Mission]:
        """Every stored mission as a :class:`Mission` (oldest first), remembered as written."""
        out: list[Mission] = []
        with self.engine.connect() as conn:
            offset = 0
            records: list[MissionRecord] = []
            while True:
                page = repo.list_missions(conn, limit=repo.MAX_PAGE, offset=offset)
                records.extend(page)
                if len(page) < repo.MAX_PAGE:
                    break
                offset += len(page)
            for rec in records:
                try:
                    m = mission_from_records(rec, repo.list_mission_uavs(conn, rec.id))
                except ValueError as e:  # a spec this version cannot validate: keep serving the others
                    log.error("mission %s in the store is not loadable, skipped: %s", rec.id, e)
                    continue
                self._store_versions[m.id] = rec.version
                self._written[m.id] = self._signature(m)
                out.append(m)
        return out


def mission_from_records(rec: MissionRecord, uavs: list[MissionUavRecord]) -> Mission:
    """A manager :class:`Mission` from its stored row and assignments (slot order)."""
    plans = [
        SlotPlan(u.uav_id, u.slot, tuple(u.neighbour_ids), u.spacing_rad, u.gap_prev_rad, u.gap_next_rad)
        for u in sorted(uavs, key=lambda u: u.slot)
    ]
    created = int(rec.created_at.timestamp() * 1e9)
    updated = int(rec.updated_at.timestamp() * 1e9)
    return Mission(
        id=rec.id,
        spec=rec.mission_spec(),
        state=rec.state,
        target_id=rec.target_id,
        slot_ids=[p.uav_id for p in plans],
        plans=plans,
        t0_ns=rec.t0_ns,
        time_scale=rec.time_scale,
        active={u.uav_id for u in uavs if u.active},
        version=rec.version,
        created_ns=created,
        updated_ns=updated,
    )
