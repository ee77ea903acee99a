"""``/healthz``, ``/readyz`` and ``/metrics`` (Prometheus text format), unauthenticated (DESIGN §5).

Served at the root (where probes and scrapers look) and under ``/api/v1`` (the versioned API).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

from protocol.plausible import KINDS
from server.api.deps import StationDep
from server.api.schemas import HealthOut, ReadyOut
from server.fleet.registry import LINK_STATES
from server.formation.mission import MISSION_STATES
from server.formation.worker import RECENT_TICKS
from server.station import Station
from server.store.outage import OUTAGE_COUNTERS, OUTAGE_GAUGES

__all__ = ["METRICS_EXAMPLE", "StationCollector", "router"]

router = APIRouter(tags=["health"])

_COUNTERS = {
    "received": "UAV state payloads received on the bus (malformed included)",
    "written": "telemetry samples committed to the store",
    "dropped": "telemetry samples dropped (writer queue full, write failed twice, or shutting down)",
    "malformed": "state payloads that did not decode or whose uav_id differs from their key",
    "gaps": "samples missing by seq (lost before reaching the ground station)",
    "out_of_order": "samples whose seq was not above the UAV's previous one",
    "batches": "telemetry transactions committed",
    "write_errors": "failed telemetry transactions (retried with backoff while the store is unreachable, else once)",
    **OUTAGE_COUNTERS,
}


class StationCollector(Collector):
    """Reads the station's counters at scrape time (no global registry: one per app)."""

    def __init__(self, station: Station) -> None:
        self.station = station

    def collect(self) -> Iterator[Any]:
        st = self.station
        c = st.counters()
        for name, doc in _COUNTERS.items():
            yield CounterMetricFamily(f"skyring_telemetry_{name}", doc, value=c[name])
        yield GaugeMetricFamily(
            "skyring_telemetry_queue_depth", "samples waiting for the writer", value=c["queue_depth"]
        )
        yield GaugeMetricFamily(
            "skyring_telemetry_max_lag_seconds", "largest reception-to-commit delay so far", value=c["max_lag_s"]
        )
        for key, (suffix, doc) in OUTAGE_GAUGES.items():
            yield GaugeMetricFamily(f"skyring_telemetry_{suffix}", doc, value=c[key])
        links = GaugeMetricFamily("skyring_uavs", "UAVs known to the fleet registry by link state", labels=["link"])
        counts: dict[str, int] = dict.fromkeys(LINK_STATES, 0)
        for u in st.fleet:
            counts[u["link"]] = counts.get(u["link"], 0) + 1
        for k, v in counts.items():
            links.add_metric([k], v)
        yield links
        missions = GaugeMetricFamily("skyring_missions", "missions managed by state", labels=["state"])
        by_state: dict[str, int] = dict.fromkeys(MISSION_STATES, 0)
        for m in st.manager.missions():
            by_state[m.state] += 1
        for state, n in by_state.items():
            missions.add_metric([state], n)
        yield missions
        quarantined = CounterMetricFamily(
            "skyring_states_quarantined",
            "UAV states quarantined by the station: implausible by kind, or of a UAV not known (unknown_uav)",
            labels=["kind"],
        )
        for kind, n in st.gate.counts().items():
            if kind in KINDS:
                quarantined.add_metric([kind], float(n))
        quarantined.add_metric(["unknown_uav"], float(st.registry.unknown_states))
        yield quarantined
        hub = st.hub.stats()
        yield GaugeMetricFamily("skyring_ws_clients", "connected WebSocket clients", value=float(hub.get("clients", 0)))
        yield CounterMetricFamily(
            "skyring_ws_dropped", "WebSocket messages dropped for slow clients", value=float(hub.get("dropped", 0))
        )
        yield CounterMetricFamily(
            "skyring_ws_events_dropped",
            "WebSocket event frames among the dropped ones (the client is told, and can fetch them)",
            value=float(hub.get("events_dropped", 0)),
        )
        yield CounterMetricFamily(
            "skyring_ws_replies_dropped",
            "WebSocket replies (pongs, acks, errors) dropped for clients that ask faster than they read",
            value=float(hub.get("replies_dropped", 0)),
        )
        yield CounterMetricFamily(
            "skyring_bus_malformed",
            "target states, liveliness tokens and command replies the station's bus refused: not decoded, "
            "or an id that is not its key's (UAV states: skyring_telemetry_malformed_total)",
            value=float(st.bus.malformed.total),
        )
        ingest = st.ingest.health()
        if ingest.worker_restarts is not None:  # storage in its own process
            yield CounterMetricFamily(
                "skyring_storage_worker_restarts", "storage worker restarts", value=float(ingest.worker_restarts)
            )
            yield GaugeMetricFamily(
                "skyring_storage_feeding",
                "1 while the storage worker relays states to the fleet watch (0: links are held)",
                value=1.0 if ingest.hearing else 0.0,
            )
        link = st.bus.router_link  # always linked with an embedded router
        yield GaugeMetricFamily(
            "skyring_zenoh_router_linked",
            "1 while the station reaches its Zenoh router (0: links held, liveliness DELETEs no news)",
            value=1.0 if link.linked else 0.0,
        )
        yield CounterMetricFamily(
            "skyring_zenoh_router_losses", "times the station's Zenoh router link went", value=float(link.losses)
        )
        yield CounterMetricFamily(
            "skyring_zenoh_unheeded_deletes",
            "liveliness DELETEs received while no router was linked (not taken as losses)",
            value=float(link.unheeded_deletes),
        )
        yield CounterMetricFamily("skyring_manager_ticks", "fleet watch ticks", value=float(st.worker.ticks))
        yield GaugeMetricFamily(
            "skyring_manager_tick_max_seconds", "longest fleet watch tick", value=float(st.worker.max_tick_s)
        )
        recent = GaugeMetricFamily(
            "skyring_manager_tick_recent_seconds",
            f"fleet watch tick durations, quantiles of the last {RECENT_TICKS} ticks (1: their longest)",
            labels=["quantile"],
        )
        for q, tick_s in st.worker.tick_quantiles().items():
            recent.add_metric([f"{q:g}"], tick_s)
        yield recent
        writer = st.services.jobs.writer
        yield GaugeMetricFamily(
            "skyring_store_writes_pending",
            "missions' and events' store writes handed over by the manager thread, not done yet",
            value=float(writer.pending),
        )
        yield CounterMetricFamily(
            "skyring_store_writes", "store writes done by the store writer", value=float(writer.writes)
        )
        yield CounterMetricFamily(
            "skyring_store_write_errors",
            "store writes that failed (retried at the next tick)",
            value=float(writer.errors),
        )
        yield GaugeMetricFamily(
            "skyring_store_write_max_seconds",
            "longest store write (waiting for the store included)",
            value=float(writer.max_write_s),
        )
        yield GaugeMetricFamily(
            "skyring_operations_in_flight",
            "operations commanding the fleet not finished (waiting for answers or for their mission's turn)",
            value=float(st.ops.busy()),
        )


@router.get("/healthz", summary="Liveness: the process serves HTTP", response_model=HealthOut)
@router.get("/api/v1/healthz", include_in_schema=False)
async def healthz(station: StationDep) -> dict[str, Any]:
    return {"status": "ok", "version": station.version}


@router.get(
    "/readyz",
    summary="Readiness: store reachable, Zenoh up, router linked, writer and manager running, recovery done",
    response_model=ReadyOut,
    responses={503: {"model": ReadyOut, "description": "not ready; checks say which part"}},
)
@router.get("/api/v1/readyz", include_in_schema=False)
def readyz(station: StationDep) -> JSONResponse:
    r = station.readiness()
    return JSONResponse(r, status_code=200 if r["ready"] else 503)


METRICS_EXAMPLE = """\
# HELP skyring_telemetry_received_total UAV state payloads received on the bus (malformed included)
# TYPE skyring_telemetry_received_total counter
skyring_telemetry_received_total 48213.0
# HELP skyring_telemetry_written_total telemetry samples committed to the store
# TYPE skyring_telemetry_written_total counter
skyring_telemetry_written_total 48209.0
# HELP skyring_telemetry_queue_depth samples waiting for the writer
# TYPE skyring_telemetry_queue_depth gauge
skyring_telemetry_queue_depth 4.0
# HELP skyring_uavs UAVs known to the fleet registry by link state
# TYPE skyring_uavs gauge
skyring_uavs{link="active"} 4.0
skyring_uavs{link="stale"} 0.0
skyring_uavs{link="lost"} 0.0
# HELP skyring_missions missions managed by state
# TYPE skyring_missions gauge
skyring_missions{state="running"} 1.0
"""
"""An excerpt of a scrape (OpenAPI example; every line of it is in a real scrape, tests check)."""


@router.get(
    "/metrics",
    summary="Prometheus metrics (text format)",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {"example": METRICS_EXAMPLE}}}},
)
@router.get("/api/v1/metrics", include_in_schema=False)
def metrics(request: Request, station: StationDep) -> Response:
    registry: CollectorRegistry | None = getattr(request.app.state, "metrics_registry", None)
    if registry is None or getattr(request.app.state, "metrics_station", None) is not station:
        registry = CollectorRegistry(auto_describe=False)
        registry.register(StationCollector(station))
        audit_limit: Collector | None = getattr(request.app.state, "audit_limit", None)
        if audit_limit is not None:  # server.api.audit: rows of unauthenticated writes
            registry.register(audit_limit)
        request.app.state.metrics_registry = registry
        request.app.state.metrics_station = station
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)
