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
import threading
from collections.abc import Iterable
from dataclasses import dataclass

from sqlalchemy import Engine

from protocol.mission import MissionSpec
from server.formation.mission import Mission, MissionState
from server.store import MissionRecord, MissionUavRecord, VersionConflict, repo, writes
from sim_core.formation import SlotPlan

__all__ = ["MissionPersister", "MissionSnapshot", "mission_from_records"]

log = logging.getLogger("skyring.server.persist")


@dataclass(frozen=True)
class _Written:
    state: str
    version: int
    updated_ns: int
    active: frozenset[str]


@dataclass(frozen=True)
class MissionSnapshot:
    """What is written of a mission, taken on the manager thread (the :class:`Mission` is that thread's):
    its row's fields and its plans in slot order with ``active``."""

    id: str
    state: MissionState
    spec: MissionSpec
    target_id: str
    time_scale: float
    t0_ns: int | None
    rows: tuple[MissionUavRecord, ...]
    signature: _Written


class MissionPersister:
    """Writes changed missions to the store and loads them back (module docstring).

    Thread-safe: :meth:`changed` runs on the manager thread, :meth:`write` and the other writes on the
    station's store writer (:class:`server.services.store_writer.StoreWriter`); :meth:`sync` is both."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._lock = threading.Lock()
        self._store_versions: dict[str, int] = {}
        self._written: dict[str, _Written] = {}

    def create(self, m: Mission) -> MissionRecord:
        """Store a new draft mission (its id, spec, target and time scale)."""
        return self.create_snapshot(self.snapshot(m))

    def create_snapshot(self, snap: MissionSnapshot) -> MissionRecord:
        """:meth:`create` of a mission's :meth:`snapshot` (on any thread)."""
        with writes(self.engine).begin() as conn:
            rec = repo.create_mission(
                conn, snap.spec, mission_id=snap.id, target_id=snap.target_id, time_scale=snap.time_scale
            )
        with self._lock:
            self._store_versions[snap.id] = rec.version
            self._written[snap.id] = snap.signature
        return rec

    def delete(self, mission_id: str) -> None:
        """Delete a mission row (its telemetry and events stay)."""
        with writes(self.engine).begin() as conn:
            repo.delete_mission(conn, mission_id)
        with self._lock:
            self._store_versions.pop(mission_id, None)
            self._written.pop(mission_id, None)

    def sync(self, missions: Iterable[Mission]) -> list[str]:
        """Write every mission that changed since its last write, here and now; the ids written (a
        failed write raises, and that mission is written again by the next call)."""
        snaps = self.changed(missions)
        for k, snap in enumerate(snaps):
            try:
                self._write(snap)
            except Exception:
                for left in snaps[k:]:  # this one and those not tried: written by the next call
                    self.forget_written(left.id)
                raise
        return [s.id for s in snaps]

    def changed(self, missions: Iterable[Mission]) -> list[MissionSnapshot]:
        """A snapshot of every mission that changed since it was last handed over (manager thread);
        each is taken as written: hand them to :meth:`write`, which forgets one that fails."""
        out = []
        with self._lock:
            written = self._written
            for m in missions:
                sig = self._signature(m)
                if written.get(m.id) == sig:
                    continue
                out.append(self.snapshot(m, sig))
                written[m.id] = sig
        return out

    def write(self, snaps: Iterable[MissionSnapshot]) -> list[str]:
        """Write these snapshots in order (the store writer's thread); the ids written. One that fails is
        logged and taken as not written, so the next :meth:`changed` hands it over again."""
        out = []
        for snap in snaps:
            try:
                self._write(snap)
            except Exception:
                log.exception("mission %s not written (written again at the next settle)", snap.id)
                self.forget_written(snap.id)
                continue
            out.append(snap.id)
        return out

    def hand_over(self, m: Mission) -> MissionSnapshot:
        """A snapshot of new mission ``m`` for :meth:`create_snapshot` (manager thread), taken as written
        from now on: no :meth:`changed` hands it over while it is being created."""
        snap = self.snapshot(m)
        with self._lock:
            self._written[m.id] = snap.signature
        return snap

    def forget_written(self, mission_id: str) -> None:
        """Take ``mission_id`` as never written: :meth:`changed` hands it over again."""
        with self._lock:
            self._written.pop(mission_id, None)

    def snapshot(self, m: Mission, signature: _Written | None = None) -> MissionSnapshot:
        """What :meth:`write` stores of ``m`` (manager thread)."""
        active = m.active
        rows = tuple(
            MissionUavRecord(
                uav_id=p.uav_id,
                slot=p.slot,
                neighbour_ids=tuple(p.neighbour_ids),
                spacing_rad=p.spacing_rad,
                gap_prev_rad=p.gap_prev_rad,
                gap_next_rad=p.gap_next_rad,
                active=p.uav_id in active,
            )
            for p in m.plans
        )
        sig = signature if signature is not None else self._signature(m)
        return MissionSnapshot(m.id, m.state, m.spec, m.target_id, m.time_scale, m.t0_ns, rows, sig)

    def _write(self, m: MissionSnapshot) -> None:
        for attempt in (1, 2):
            with self._lock:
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
                    repo.replace_mission_uavs(conn, m.id, list(m.rows))
                with self._lock:
                    self._store_versions[m.id] = rec.version
                return
            except VersionConflict as e:
                log.warning("mission %s changed in the store behind the manager (%s); writing again", m.id, e)
                with self._lock:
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
