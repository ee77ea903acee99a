"""The running ground station: every part wired together, started and stopped in order (DESIGN §1, §4–§7).

:class:`Station` is built by the app factory's lifespan (:mod:`server.app`) from validated
:class:`~server.settings.Settings` and owns:

* the store: Alembic ``upgrade`` at start, one engine and the :class:`~server.formation.persist.MissionPersister`;
* one Zenoh session: an embedded router on ``settings.zenoh_listen`` (default
  ``tcp/127.0.0.1:7447``), or a client of the routers in ``SKYRING_ZENOH_CONNECT`` / the
  Zenoh config file; on it the :class:`~server.bus.zenoh_bus.ZenohBus`. As a client, the station
  watches its router link every tick (:mod:`server.bus.router_link`): while it has no router the
  fleet registry holds its links as for a deaf storage feed, liveliness DELETEs are no news, and
  ``/readyz``'s ``router`` check fails; when the router returns the tokens are re-read and
  missions go on without a re-plan;
* the ingest (:func:`server.ingest.source.open_ingest`), the bus's one source of states: by default
  a separate storage process decodes, counts and stores every sample (so that storing never
  competes for this interpreter's GIL with the API and the fleet watch) and relays the newest
  state per UAV every 10 ms; ``SKYRING_INGEST_PROCESS=false`` subscribes and stores in this
  process instead. Its counters are ``/metrics``' telemetry, its health ``/readyz``'s ``writer``
  check, and while its feed is down the fleet registry holds its links
  (:meth:`~server.fleet.registry.FleetRegistry.set_hearing`: a storage restart must not lose the fleet);
* the live buffer (:class:`~server.ingest.states.LiveBuffer`), registered on the bus: the newest
  state per UAV of each mission for the WebSocket fan-out;
* the fleet registry, the formation manager and the fleet supervisor, all owned by one
  :class:`~server.formation.worker.ManagerWorker` thread: API operations are jobs on it
  (:class:`~server.services.jobs.ManagerJobs`), and between them a 10 Hz tick drains the inbox,
  judges links, re-plans, updates the live mission monitors (:class:`~server.services.live.LiveMetrics`),
  persists changed missions, stores the events and refreshes the fleet snapshot the API serves.
  The thread never waits on the fleet: operations that command it (starts, aborts, joins, fleet
  commands, re-plans after a loss, recovery) are :class:`~server.formation.ops.OpRunner` operations
  (:attr:`ops`) whose command batches go out on sender threads and whose answers come back as jobs;
* the token :class:`~server.api.auth.Authenticator` (first admin token from ``SKYRING_ADMIN_TOKEN``,
  or created and announced once) and the WebSocket :class:`~server.hub.fanout.Hub`;
* the application services the API calls (:attr:`services`, :mod:`server.services`): missions,
  mission data, fleet and commands, tokens, and the :class:`~server.services.events.EventLog`
  through which every event (the manager's, the monitors' alerts, the API's audits) is stored in
  ``events`` and fanned out to WebSocket subscribers (the manager's are also published on
  ``{prefix}/gcs/events``).

Restart recovery: the first job loads every stored mission, listens until every UAV of a
running mission has been heard (through :meth:`IngestSource.listening
<server.ingest.source.IngestSource.listening>`, since the storage worker may not relay yet; at most
``lost_after_s``; agents retry their router link every second,
:data:`protocol.zenoh_config.RECONNECT_RETRY`), and hands the missions to :meth:`FormationManager.take_over
<server.formation.manager.FormationManager.take_over>`, whose reconciliations (operations, one per
running mission) continue running missions without re-assigning UAVs that already fly them; the
fleet watch resumes at once (a loss waits for its mission's reconciliation). :attr:`recovered`
turns True when every reconciliation is done.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import zenoh
from sqlalchemy import text

from protocol import Keys
from protocol.zenoh_config import build_config
from server.api.auth import Authenticator
from server.bus.credentials import BusAuth, resolve_bus_auth
from server.bus.zenoh_bus import ZenohBus
from server.early import EarlyStart
from server.fleet.commands import CommandPolicy
from server.fleet.inbox import BusInbox
from server.fleet.registry import FleetRegistry
from server.formation.manager import FormationManager, OperationResult
from server.formation.persist import MissionPersister
from server.formation.supervisor import FleetSupervisor
from server.formation.worker import ManagerWorker
from server.hub.fanout import Hub
from server.ingest.source import IngestSource, open_ingest, spawn_ingest
from server.ingest.states import LiveBuffer
from server.live.targets import TargetTracks
from server.services import Services, build_services
from server.services.events import EventLog
from server.services.missions import mission_exists
from server.settings import Settings
from server.store import make_engine, upgrade

__all__ = ["Station"]

log = logging.getLogger("skyring.server")

_FREEZE_EVERY_S = 10.0
"""Long-lived objects are frozen (``gc.freeze``) at most this often, when the fleet or missions change."""
_GATED = ("assigned", "running")
"""Missions whose states the plausibility gate judges with their own limits (the others: the fleet's)."""
_FANOUT_PERIOD_S = 0.005
"""Newest states are handed to the hub this often (the hub batches frames to each client's rate)."""


def _announce(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


class Station:
    """The ground station's runtime (module docstring). :meth:`start` then :meth:`stop`, once."""

    def __init__(
        self,
        settings: Settings,
        *,
        version: str,
        announce: Callable[[str], None] = _announce,
        early: EarlyStart | None = None,
    ) -> None:
        self.settings = settings
        self._early = early
        """What ``skyring serve`` started before importing the station (:mod:`server.early`), taken by start()."""
        self.version = version
        self.keys = Keys(settings.key_prefix)
        self._announce = announce
        self.started_ns = 0
        self.recovered = False
        """Recovery done: the stored missions taken over and each running one reconciled with its fleet."""
        self._taken_over = False
        self.recovery_error: str | None = None
        self._fanout_task: asyncio.Task[None] | None = None
        self._closed = False
        self._ticks = 0
        self.bus_auth = BusAuth()  # resolved by start(): the settings' credentials, or per-run ones

    @property
    def fleet(self) -> tuple[dict[str, Any], ...]:
        """Snapshot of the fleet registry (one dict per UAV, by id; ``last_state`` a UavState), refreshed
        every tick for small fleets and every 0.5 s beyond 200 UAVs (empty before :meth:`start`)."""
        services: Services | None = getattr(self, "services", None)
        return services.fleet.snapshot if services is not None else ()

    # -- lifetime ---------------------------------------------------------------------------
    def start(self) -> None:
        """Open everything (blocking; the lifespan runs it in a thread). Raises on a failed part."""
        s = self.settings
        self.started_ns = time.time_ns()
        taken = self._early.take() if self._early is not None else None
        if taken is not None:  # skyring serve spawned the worker before importing the station
            self.bus_auth, spawned = taken
        else:
            self.bus_auth = resolve_bus_auth(s)
            # first the storage worker, held: its imports (~1 s) run on the other core while this process
            # migrates the store and opens the router; released by open_ingest (issue 16 target 6)
            spawned = spawn_ingest(s, self.keys, bus_auth=self.bus_auth)
        try:
            upgrade(s.database_url)
            self.engine = make_engine(s.database_url)
            config = self._zenoh_config()
            self.session = zenoh.open(config)
            self.ingest: IngestSource = open_ingest(
                s, self.engine, self.session, self.keys, bus_auth=self.bus_auth, spawned=spawned
            )
        except BaseException:
            if spawned is not None:
                spawned.close()  # the held worker exits, having opened nothing
            raise
        self.auth = Authenticator(self.engine, enabled=s.auth_enabled)
        secret = s.admin_token.get_secret_value() if s.admin_token is not None else None
        created = self.auth.bootstrap_admin(secret)
        if created is not None:
            self._announce(
                f"skyring serve: first start, created an admin token (shown only now, store it safely):\n  {created}"
            )
        self.persister = MissionPersister(self.engine)
        self.hub = Hub(
            version=self.version,
            max_rate_hz=s.ws_max_rate_hz,
            queue_size=s.ws_queue_size,
            max_message_bytes=s.ws_max_message_bytes,
            mission_exists=functools.partial(mission_exists, self.engine),
        )
        self.events = EventLog(
            self.engine, publish=self.hub.publish_events, publish_station=self.hub.publish_station_events
        )
        # implausible states reach none of the station's consumers (issue 15): the ingest judged them
        # once, where they are stored (the storage worker, or here), and delivers only the admitted
        self.gate = self.ingest.gate
        if not s.plausibility_gate:
            log.warning(
                "the plausibility gate is off (SKYRING_PLAUSIBILITY_GATE=false): every UAV state is believed, "
                "an impossible one too (for measuring the gate's cost only)"
            )
        client = json.loads(config.get_json("mode")) == "client"  # of a separate router: watch the link
        self.bus = ZenohBus(self.session, self.keys, states=self.ingest, router_required=client)
        self.live = LiveBuffer()
        self._live_reg = self.bus.on_states(self.live.on_states)
        self.targets = TargetTracks()
        self._target_reg = self.bus.on_target_state(self.targets.note)
        self.registry = FleetRegistry(
            stale_after_s=s.stale_after_s, lost_after_s=s.lost_after_s, admit_tokenless=s.fleet_admit_tokenless
        )
        self.inbox = BusInbox(self.bus, gate=self.gate)
        self.registry.set_hearing(self.ingest.health().hearing)  # a worker's feed: once it relays states
        self.manager = FormationManager(
            self.bus,
            self.registry,
            policy=CommandPolicy(timeout_s=s.command_timeout_s, attempts=s.command_attempts),
            on_event=self.events.queue,
        )
        self._frozen_shape: tuple[int, int, int] = (-1, -1, -1)
        self._frozen_at_s = -math.inf
        gc.freeze()  # the imports, the app and the store's metadata live as long as the station
        self.worker = ManagerWorker(self._tick)
        self.services = build_services(
            engine=self.engine,
            manager=self.manager,
            registry=self.registry,
            persister=self.persister,
            events=self.events,
            submit=self.worker.submit,
            revoker=self.auth,
            separation_horizontal_m=s.separation_horizontal_m,
            separation_vertical_m=s.separation_vertical_m,
            publish_metrics=self.hub.publish_metrics,
            targets=self.targets,
            live_uavs_per_tick=s.live_uavs_per_tick,
        )
        self.ops = self.services.jobs.ops
        self.supervisor = FleetSupervisor(self.manager, self.inbox, run_op=self.ops.run)  # never waits on the fleet
        self.worker.start()
        self.worker.submit(self._recover)

    def _zenoh_config(self) -> zenoh.Config:
        s = self.settings
        if s.embedded_router:
            for e in s.exposed_zenoh_listen if self.bus_auth.station is None else ():
                log.warning(
                    "the Zenoh router listens on %s, beyond this machine: Zenoh authenticates no one, so "
                    "anyone who reaches it can publish UAV states and command the agents (keep it on a "
                    "trusted network, or set TLS and access control in SKYRING_ZENOH_CONFIG_FILE)",
                    e,
                )
            return build_config(
                mode="router",
                listen=s.zenoh_listen,
                multicast_scouting=False,
                credentials=self.bus_auth.station,
                acl_file=self.bus_auth.acl,
            )
        return build_config(
            mode="client" if s.zenoh_connect else None,
            connect=s.zenoh_connect,
            config_file=s.zenoh_config_file,
            credentials=self.bus_auth.station,
            acl_file=self.bus_auth.acl,
        )

    async def start_background(self) -> None:
        """Start the asyncio side (the live fan-out task); call from the event loop after :meth:`start`."""
        self._fanout_task = asyncio.create_task(self._fanout(), name="skyring-fanout")

    async def stop_background(self) -> None:
        """Stop the asyncio side: the fan-out task and every WebSocket client."""
        if self._fanout_task is not None:
            self._fanout_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._fanout_task
        await self.hub.close()

    def stop(self) -> None:
        """Stop everything that :meth:`start` opened, in reverse order (blocking, idempotent)."""
        if self._closed:
            return
        self._closed = True
        parts: list[tuple[str, Callable[[], object]]] = [
            ("worker", lambda: self.worker.stop()),
            ("ops", lambda: self.ops.close()),  # operations in flight fail at once: no caller hangs
            ("manager", lambda: self.manager.close()),
            ("services", lambda: self.services.jobs.close()),  # the store writes handed over, written
            ("inbox", lambda: self.inbox.close()),
            ("_live_reg", lambda: self._live_reg.cancel()),
            ("bus", lambda: self.bus.close()),
            ("session", lambda: self.session.close()),  # type: ignore[no-untyped-call]
            ("ingest", lambda: self.ingest.close()),
            ("engine", lambda: self.engine.dispose()),
            ("bus_auth", lambda: self.bus_auth.close()),
        ]
        for attr, fn in parts:
            if not hasattr(self, attr):
                continue  # start() failed before this part was opened
            try:
                fn()
            except Exception:
                log.exception("stopping %s failed", attr)

    # -- on the manager thread ------------------------------------------------------------
    def _recover(self) -> None:
        try:
            missions = self.persister.load_all()
            expected = {u for m in missions if m.state == "running" for u in m.slot_ids}
            with self.ingest.listening():  # the storage worker may not relay states yet
                self._listen_for(expected)
            reconciling = [self.ops.run(mission_id, op) for mission_id, op in self.manager.take_over(missions).items()]
        except Exception as e:
            self._recovered(f"{type(e).__name__}: {e}")
            log.exception("mission recovery failed")
            return
        finally:
            self._taken_over = True  # the fleet watch goes on (a loss waits for its mission's reconciliation)
            self.services.jobs.settle()
        if not reconciling:
            self._recovered(None)
            return
        left = [len(reconciling)]

        def done(f: Future[OperationResult]) -> None:  # the manager thread, or the one that stops the station
            error = f.exception()
            if error is not None and self.recovery_error is None:
                self.recovery_error = f"{type(error).__name__}: {error}"
                log.error("reconciling a mission failed: %s", self.recovery_error)
            left[0] -= 1
            if not left[0]:
                log.info("recovered %d running mission(s)", len(reconciling))
                self._recovered(self.recovery_error)

        for f in reconciling:
            f.add_done_callback(done)

    def _recovered(self, error: str | None) -> None:
        self.recovery_error = error
        self.recovered = True

    def _listen_for(self, expected: set[str]) -> None:
        """Hear the fleet before recovery: until every UAV of a running mission has sent a state,
        at most ``lost_after_s`` (a UAV silent that long would be lost anyway), at least 0.3 s."""
        start = time.monotonic()
        deadline = start + self.settings.lost_after_s
        while True:
            self.inbox.drain_into(self.registry)
            now = time.monotonic()
            heard = {u for u in expected if (r := self.registry.get(u)) is not None and r.last_state is not None}
            if (heard == expected and now - start >= 0.3) or now >= deadline:
                break
            time.sleep(0.05)
        if heard != expected:
            log.warning("recovering without hearing %s", ", ".join(sorted(expected - heard)))

    def _tick(self) -> None:
        self.ingest.poll()  # restarts a dead storage worker
        self.registry.set_hearing(*self._hearing())
        if not self._taken_over:
            return
        self.gate.follow((m.id, m.spec, m.time_scale) for m in self.manager.missions() if m.state in _GATED)
        self.supervisor.step()
        self.services.live.update(time.time_ns())
        self.services.jobs.settle()
        self._ticks += 1
        if len(self.registry) <= 200 or self._ticks % 5 == 0:
            self.services.fleet.refresh()
        self._freeze_long_lived()

    def _hearing(self) -> tuple[bool, float | None]:
        """Whether the fleet can be heard now: the storage feed is up and, deployed, the router link
        (:meth:`ZenohBus.poll_router <server.bus.zenoh_bus.ZenohBus.poll_router>`, observed here);
        when not, deaf since the earliest last sign that the failed part worked (None: now)."""
        h = self.ingest.health()
        link = self.bus.poll_router()
        if h.hearing and link.hearing:
            return True, None
        feed = None if h.hearing else h.deaf_since_mono_s
        signs = [t for t in (feed, self.bus.router_deaf_since_mono_s) if t is not None]
        return False, min(signs) if signs else None

    def _freeze_long_lived(self) -> None:
        """Move what the station holds for long (the app, the fleet's records, the missions and their
        monitors) out of the collector's reach once the fleet or the missions change, at most every
        :data:`_FREEZE_EVERY_S`: a full collection otherwise walks all of it (measured: ~100 ms
        pauses of the whole station, GIL held, every 10-14 s with 1000 UAVs)."""
        shape = (len(self.registry), len(self.services.live), len(self.manager.missions()))
        now_s = time.monotonic()
        if shape != self._frozen_shape and now_s - self._frozen_at_s >= _FREEZE_EVERY_S:
            gc.freeze()
            self._frozen_shape, self._frozen_at_s = shape, now_s

    # -- live fan-out -----------------------------------------------------------------------
    async def _fanout(self) -> None:
        """Every 5 ms: the newest state per UAV of each mission to the hub (if anyone listens)."""
        while True:
            await asyncio.sleep(_FANOUT_PERIOD_S)
            try:
                live = self.live.take()
                if not live or not self.hub.stats().get("clients"):
                    continue
                for mission_id, states in live.items():
                    self.hub.publish_states(mission_id, states)
            except Exception:
                log.exception("live fan-out failed")

    # -- health -----------------------------------------------------------------------------
    def readiness(self) -> dict[str, Any]:
        """Checks for ``/readyz``: store reachable, Zenoh session open, router link up (deployed as a client
        of a separate router), writer and manager alive, recovery done."""
        checks: dict[str, str] = {}
        try:
            with self.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            checks["store"] = "ok"
        except Exception as e:
            checks["store"] = f"unreachable: {type(e).__name__}"
        checks["zenoh"] = "ok" if not self.session.is_closed() else "closed"
        checks["router"] = self.bus.router_link.check(time.monotonic())  # always ok with an embedded router
        checks["writer"] = self.ingest.health().storing
        checks["manager"] = "ok" if self.worker.alive else "stopped"
        checks["recovery"] = (
            "ok" if self.recovered and self.recovery_error is None else (self.recovery_error or "in progress")
        )
        return {"ready": all(v == "ok" for v in checks.values()), "checks": checks}

    def counters(self) -> dict[str, float]:
        """Telemetry counters for ``/metrics``: the ingest's (the storage worker's, or this process's)."""
        return self.ingest.counters()
