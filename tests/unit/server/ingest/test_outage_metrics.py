"""The telemetry writer's outage figures reach /metrics: through the storage worker's counters
(monotonic ones summed over worker restarts, gauges the current worker's) and the collector."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, cast

from prometheus_client import CollectorRegistry, generate_latest

from protocol import MalformedCounter
from server.api.routes.health import StationCollector
from server.bus.router_link import RouterWatch
from server.ingest.source import IngestHealth
from server.ingest.states import StateGate
from server.ingest.storage_process import COUNTER_KEYS, StorageProcess
from server.station import Station
from server.store.outage import OUTAGE_COUNTERS, OUTAGE_GAUGES

_REPORT = {"written": 10, "dropped": 3, "dropped_queue_full": 3, "dropped_write_failed": 0, "outages": 1,
           "commits_recovered": 1, "max_queue_depth": 2750, "store_unavailable": 0, "outage_s": 5.5,
           "catch_up_s": 0.45, "queue_depth": 0, "queue_maxsize": 100_000, "max_lag_s": 6.0}  # fmt: skip


def test_the_storage_process_sums_outage_counters_over_restarts_and_keeps_the_current_gauges() -> None:
    storage = StorageProcess(database_url="sqlite:///unused.db", prefix="skyring")
    storage._latest = dict(_REPORT)  # a first worker's last report
    storage._fold()  # ... which then died
    storage._latest = {**_REPORT, "outages": 2, "max_queue_depth": 10, "store_unavailable": 1, "outage_s": 1.0}
    c = storage.counters()
    assert set(OUTAGE_COUNTERS) <= set(COUNTER_KEYS)
    assert (c["outages"], c["commits_recovered"], c["dropped_queue_full"]) == (3.0, 2.0, 6.0)
    assert (c["max_queue_depth"], c["store_unavailable"], c["outage_s"], c["catch_up_s"]) == (10.0, 1.0, 1.0, 0.45)


def test_the_collector_exposes_the_outage_counters_and_gauges() -> None:
    counters: dict[str, float] = {k: 0.0 for k in ("received", "malformed", "gaps", "out_of_order", "batches",
                                                   "write_errors")}  # fmt: skip
    counters.update({k: float(v) for k, v in _REPORT.items()})
    station: Any = SimpleNamespace(
        counters=lambda: counters,
        fleet=[],
        manager=SimpleNamespace(missions=lambda: []),
        hub=SimpleNamespace(stats=lambda: {}),
        ingest=SimpleNamespace(health=lambda: IngestHealth("ok", True, None, None)),  # in-process storage
        worker=SimpleNamespace(ticks=0, max_tick_s=0.0, tick_quantiles=lambda: {0.5: 0.01, 0.99: 0.05, 1.0: 0.08}),
        ops=SimpleNamespace(busy=lambda: 2),
        services=SimpleNamespace(
            jobs=SimpleNamespace(writer=SimpleNamespace(pending=3, writes=40, errors=1, max_write_s=0.7))
        ),
        gate=StateGate(),
        registry=SimpleNamespace(unknown_states=0),
        bus=SimpleNamespace(  # embedded router
            router_link=RouterWatch(required=False, now_mono_s=0.0).state, malformed=MalformedCounter()
        ),
    )
    registry = CollectorRegistry(auto_describe=False)
    registry.register(StationCollector(cast(Station, station)))
    scrape = generate_latest(registry).decode()
    for line in [
        "skyring_telemetry_outages_total 1.0",
        'skyring_manager_tick_recent_seconds{quantile="0.99"} 0.05',
        "skyring_operations_in_flight 2.0",
        "skyring_store_writes_pending 3.0",
        "skyring_store_writes_total 40.0",
        "skyring_store_write_errors_total 1.0",
        "skyring_store_write_max_seconds 0.7",
        "skyring_telemetry_commits_recovered_total 1.0",
        "skyring_telemetry_dropped_queue_full_total 3.0",
        "skyring_telemetry_dropped_write_failed_total 0.0",
        "skyring_telemetry_max_queue_depth 2750.0",
        "skyring_telemetry_store_unavailable 0.0",
        "skyring_telemetry_outage_seconds 5.5",
        "skyring_telemetry_catch_up_seconds 0.45",
        "# TYPE skyring_telemetry_catch_up_seconds gauge",
        "# TYPE skyring_telemetry_outages_total counter",
    ]:
        assert line in scrape.splitlines(), line
    for key, (suffix, doc) in OUTAGE_GAUGES.items():
        assert f"# HELP skyring_telemetry_{suffix} {doc}" in scrape, key
