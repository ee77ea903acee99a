"""A mission's data: graph, stored telemetry (decimated, streamed as CSV, or as aligned replay
frames with its stored span), metrics, events (DESIGN §5, §6).

:class:`MissionData` answers the read-only routes under ``/missions/{id}/``. Every read first
checks that the mission is stored (:class:`~server.services.errors.MissionNotFound`), then that
a time window is ordered (:class:`~server.services.errors.InvalidParameter`). Times are mission
seconds; telemetry columns are :data:`server.store.repo.TELEMETRY_COLUMNS` (ENU metres,
radians, m/s).

Replay frames (:meth:`MissionData.frames`): frame k is mission time ``since_s + k * step_s`` and
holds, per UAV, its newest sample within half a step (:func:`server.store.repo.telemetry_frame_rows`),
columnar: ``columns[name][u][k]`` for the UAVs of the stored span in ``uav_ids`` order, ``None``
where a UAV has no sample. The answer is byte-bounded: at most :data:`MAX_FRAME_CELLS` UAV-frames
(about 80 bytes of JSON each, so a few MB); a longer window is cut and ``next_since_s`` says where
the next page starts.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine

from protocol.mission import slot_ids as spec_slot_ids
from server.services.errors import InvalidParameter
from server.services.events import EventFilter, EventLog, EventOut
from server.services.missions import MissionService, MissionView
from server.store import repo
from sim_core.formation import graph_of

__all__ = ["CSV_CHUNK_ROWS", "MAX_FRAME_CELLS", "MissionData", "MissionGraph", "csv_text"]

CSV_CHUNK_ROWS = 2000
"""Rows per chunk of a streamed CSV export."""
MAX_FRAME_CELLS = 50_000
"""At most this many (UAV, frame) cells in one answer of :meth:`MissionData.frames`."""
MAX_FRAMES_EXACT = 10**7
"""A window/step asking for more frames than this is refused (its count would lose precision)."""


@dataclass(frozen=True)
class MissionGraph:
    """A mission's information graph: the mission, its slot order and the graph
    (:meth:`sim_core.graph.InformationGraph.as_dict`: adjacency, degrees, Laplacian, eigenvalues ...)."""

    mission: MissionView
    slot_ids: list[str]
    graph: dict[str, Any]


def csv_text(rows: Iterable[Sequence[Any]]) -> str:
    """Rows as CSV lines (``\\n`` ends, None as an empty field)."""
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    for row in rows:
        out.writerow(["" if v is None else v for v in row])
    return buf.getvalue()


def _window(since_s: float | None, until_s: float | None) -> None:
    if since_s is not None and until_s is not None and since_s > until_s:
        raise InvalidParameter(f"since_s ({since_s}) is after until_s ({until_s})")


class MissionData:
    """Reads of a mission's data (module docstring). ``live``: the latest live metrics of a running mission, or None."""

    def __init__(
        self,
        engine: Engine,
        missions: MissionService,
        events: EventLog,
        *,
        live: Callable[[str], dict[str, Any] | None],
    ) -> None:
        self.engine = engine
        self.missions = missions
        self.events_log = events
        self._live = live

    def graph(self, mission_id: str) -> MissionGraph:
        """The mission's information graph (CONTROL_SPEC §9.4) over its slot order: the formation
        flown, or before a start the one its spec would give."""
        view = self.missions.get(mission_id)
        rec = view.record
        if view.uavs:
            slot_ids = [u.uav_id for u in sorted(view.uavs, key=lambda u: u.slot)]
        else:
            slot_ids = spec_slot_ids(rec.mission_spec())
        g: dict[str, Any] = graph_of("ring" if rec.architecture == "ring" else "chain", slot_ids).as_dict()
        return MissionGraph(view, slot_ids, g)

    def telemetry(
        self, mission_id: str, uav_id: str | None, since_s: float | None, until_s: float | None, max_points: int
    ) -> list[dict[str, Any]]:
        """Stored samples in [since_s, until_s], decimated to at most ``max_points`` per UAV, as column dicts."""
        self.missions.get(mission_id)
        _window(since_s, until_s)
        with self.engine.connect() as conn:
            rows = repo.telemetry_rows(conn, mission_id, uav_id, since_s, until_s, max_points)
        return [{name: getattr(r, name) for name in repo.TELEMETRY_COLUMNS} for r in rows]

    def telemetry_csv(
        self, mission_id: str, uav_id: str | None, since_s: float | None, until_s: float | None
    ) -> Iterator[str]:
        """Every stored sample as CSV, header first, in chunks of :data:`CSV_CHUNK_ROWS` rows
        (the mission and the window are checked now, the rows read as the chunks are taken)."""
        self.missions.get(mission_id)
        _window(since_s, until_s)

        def chunks() -> Iterator[str]:
            yield csv_text([repo.TELEMETRY_COLUMNS])
            batch: list[Sequence[Any]] = []
            with self.engine.connect() as conn:
                for row in repo.iter_telemetry(conn, mission_id, uav_id, since_s, until_s):
                    batch.append(row)
                    if len(batch) == CSV_CHUNK_ROWS:
                        yield csv_text(batch)
                        batch = []
            yield csv_text(batch)

        return chunks()

    def span(self, mission_id: str) -> dict[str, Any]:
        """The stored time span of the mission's telemetry: first and last ``t_s``, sample count, UAVs."""
        self.missions.get(mission_id)
        with self.engine.connect() as conn:
            sp = repo.telemetry_span(conn, mission_id)
        return {"mission_id": mission_id, "first_t_s": sp.first_t_s, "last_t_s": sp.last_t_s,
                "samples": sp.samples, "uav_ids": sp.uav_ids}  # fmt: skip

    def frames(self, mission_id: str, since_s: float | None, until_s: float | None, step_s: float) -> dict[str, Any]:
        """Aligned frames over [since_s, until_s] every ``step_s`` (module docstring); the window
        defaults to the stored span. Nothing stored: no frames."""
        self.missions.get(mission_id)
        _window(since_s, until_s)
        if not (math.isfinite(step_s) and step_s > 0):
            raise InvalidParameter(f"step_s must be a finite number > 0, not {step_s}")
        with self.engine.connect() as conn:
            sp = repo.telemetry_span(conn, mission_id)
            since = since_s if since_s is not None else sp.first_t_s
            until = until_s if until_s is not None else sp.last_t_s
            out: dict[str, Any] = {"mission_id": mission_id, "step_s": step_s, "uav_ids": sp.uav_ids,
                                   "first_t_s": sp.first_t_s, "last_t_s": sp.last_t_s}  # fmt: skip
            if since is None or until is None or not sp.uav_ids or until < since:
                return {**out, "since_s": since, "until_s": until, "t_s": [], "columns": {}, "next_since_s": None}
            wanted = math.floor((until - since) / step_s + 1e-9) + 1
            if wanted > MAX_FRAMES_EXACT:
                raise InvalidParameter(f"{wanted} frames asked for (window / step_s); at most {MAX_FRAMES_EXACT}")
            fits = max(1, MAX_FRAME_CELLS // len(sp.uav_ids))
            n = min(wanted, fits)
            rows = repo.telemetry_frame_rows(conn, mission_id, since, step_s, n)
        col = {u: i for i, u in enumerate(sp.uav_ids)}
        columns: dict[str, list[list[Any]]] = {c: [[None] * n for _ in sp.uav_ids] for c in repo.FRAME_COLUMNS}
        for k, uav, *values in rows:
            u = col.get(uav)
            if u is None:
                continue
            for name, v in zip(repo.FRAME_COLUMNS, values, strict=True):
                columns[name][u][k] = bool(v) if name == "degraded" and v is not None else v
        return {
            **out,
            "since_s": since,
            "until_s": since + (n - 1) * step_s,
            "t_s": [since + k * step_s for k in range(n)],
            "columns": columns,
            "next_since_s": since + n * step_s if n < wanted else None,
        }

    def metrics(self, mission_id: str) -> dict[str, Any]:
        """Stored sample counts per UAV, the formation's size and spacing, and the live metrics when running."""
        view = self.missions.get(mission_id)
        rec, uavs = view.record, view.uavs
        with self.engine.connect() as conn:
            stored = repo.telemetry_count_by_uav(conn, mission_id)
        live = self._live(mission_id)
        out: dict[str, Any] = {
            "mission_id": rec.id,
            "state": rec.state,
            "live": live is not None,
            "stored_samples": stored,
            "stored_samples_total": sum(stored.values()),
            "n_uavs": sum(1 for u in uavs if u.active),
            "spacing_deg": math.degrees(uavs[0].spacing_rad) if uavs else None,
        }
        if live is not None:
            out.update({k: v for k, v in live.items() if k not in out})
        return out

    def events(self, mission_id: str, where: EventFilter, *, limit: int, offset: int) -> list[EventOut]:
        """A page of the mission's events, oldest first, those ``where`` chooses (its window checked)."""
        self.missions.get(mission_id)
        _window(where.since_s, where.until_s)
        return self.events_log.of_mission(mission_id, limit=limit, offset=offset, where=where)
