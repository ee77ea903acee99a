"""Agent host: K simulated UAVs in one process, each with its own Zenoh keys (DESIGN §4).

Per vehicle: a liveliness token ``{prefix}/alive/uav/{id}``, a command queryable
``{prefix}/uav/{id}/cmd``, its state published on ``{prefix}/uav/{id}/state`` (congestion
control BLOCK), and the keys it reads: exactly its neighbours' state keys and its mission's
target key — the information architecture *is* the set of keys each vehicle reads, even when
a neighbour lives in the same process. The host declares one Zenoh subscriber per key that
any of its vehicles reads (a ring neighbour's state is read by two vehicles, the target by a
whole mission), so each sample crosses the session once and is decoded once; it goes to
exactly the vehicles that read that key. A state one of the host's own vehicles publishes goes
out over Zenoh to other sessions only, and to the host's readers of its key directly, as the
sample they would have decoded (same numbers, no loopback and no second decode); the host's
subscribers take samples from other sessions only (``Locality.REMOTE``), so nothing is
delivered twice. A neighbour state from another session that is implausible after the last one
accepted from that neighbour (:mod:`protocol.plausible`, the mission's limits) is ignored and
counted by kind (``implausible`` in the stats). The control loop thread applies commands, steps the vehicles
(:mod:`uav_agent.engine`) and publishes. A bad payload is counted and logged at most once per
second per source, never fatal. ``{prefix}/agent/{host_id}/stats`` answers with counters.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import msgspec
import zenoh

from protocol import (
    ENCODING,
    MAX_COMMAND_BYTES,
    Command,
    CommandReply,
    DecodeError,
    Keys,
    MalformedCounter,
    TargetState,
    UavState,
    decode,
    encode,
)
from protocol.plausible import PlausibilityLimits, PlausibilityTracker
from uav_agent.engine import QUIET_EARLY_NS, EngineConfig, EngineStats, advance
from uav_agent.vehicle import Sample, Vehicle, neighbour_limits

__all__ = ["AgentHost", "HostStats"]

log = logging.getLogger("skyring.agent")
SUBSCRIBER_QUEUE = 64
"""Samples a subscription buffers between two loop iterations (oldest dropped beyond)."""
WAKE_MARGIN_S = 0.0005
"""How long after a tick is due the loop wakes for it (wall s)."""
REPLY_MEMORY = 64
"""Replies remembered per vehicle, so a retried command_id is answered without acting twice."""

_BY_MISSION_NONE: dict[str | None, PlausibilityLimits] = {}
"""Per-mission limits for a neighbour's state: none, the readers' own limits decide (``neighbour_limits``)."""


@dataclass
class HostStats:
    """Counters of one host (reported by the stats queryable)."""

    published: int = 0
    publish_errors: int = 0
    commands: int = 0
    refused: int = 0
    loop_iterations: int = 0
    max_loop_busy_s: float = 0.0
    engine: EngineStats = field(default_factory=EngineStats)


class _Links:
    """One vehicle's Zenoh entities and the keys it reads."""

    def __init__(self, state_key: str) -> None:
        self.state_key = state_key
        self.token: Any = None
        self.queryable: Any = None
        self.publisher: Any = None
        self.reads: dict[str, str] = {}
        """key -> neighbour id or "target": the keys this vehicle reads (its information architecture)."""
        self.replies: OrderedDict[str, CommandReply] = OrderedDict()


@dataclass
class _Subscription:
    """The host's one subscriber on a key (ring channel) and the vehicles that read it, in order."""

    subscriber: Any
    who: str
    readers: list[Vehicle]


class AgentHost:
    """Runs vehicles on one Zenoh session until :meth:`stop` (thread-safe)."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicles: list[Vehicle],
        *,
        keys: Keys | None = None,
        cfg: EngineConfig | None = None,
        host_id: str = "agent",
    ) -> None:
        self.session = session
        self.keys = keys or Keys()
        self.cfg = cfg or EngineConfig()
        self.host_id = host_id
        self.vehicles = {v.uav_id: v for v in vehicles}
        if len(self.vehicles) != len(vehicles):
            raise ValueError("vehicle ids must be unique in a host")
        self.stats = HostStats()
        self.malformed = MalformedCounter(logger=log)
        self._links = {uid: _Links(self.keys.uav_state(uid)) for uid in self.vehicles}
        self._subs: dict[str, _Subscription] = {}
        self._commands: deque[tuple[str, Any, Command]] = deque()
        self._stop = threading.Event()
        self._wake = threading.Event()  # set by a command or stop(): the loop answers without waiting a tick
        self._lock = threading.Lock()  # guards vehicles against the stats queryable's reader thread
        self._stats_q: Any = None
        self.plausible = PlausibilityTracker()
        """Neighbour states judged (issue 15): their baselines and the implausible ones by kind."""
        self.latency_ns: deque[int] = deque(maxlen=50_000)
        """Recent neighbour-state latencies: receive wall time minus the sender's stamp_ns (for a
        neighbour in this host: the time from the loop pass's stamp to the hand-over)."""

    # -- lifecycle --------------------------------------------------------------------------
    def declare(self) -> None:
        """Declare every vehicle's token and queryable, and the stats queryable."""
        for uid in self.vehicles:
            links = self._links[uid]
            # run on Zenoh's own thread (it only decodes and queues the command): a plain callable
            # would get a Python thread of its own, one per vehicle (1000 idle threads per host)
            on_query = zenoh.handlers.Callback(self._on_query_for(uid), indirect=False)
            links.queryable = self.session.declare_queryable(self.keys.uav_cmd(uid), on_query)
            # a declared publisher caches its route: session.put re-resolves it against every
            # declared queryable and token (zenoh 1.10: ~150 us per put with 1000 of each)
            links.publisher = self.session.declare_publisher(
                links.state_key,
                encoding=ENCODING,
                congestion_control=zenoh.CongestionControl.BLOCK,
                allowed_destination=zenoh.Locality.REMOTE,  # this host's readers get it in _publish_state_of
            )
            links.token = self.session.liveliness().declare_token(self.keys.alive_uav(uid))
        self._stats_q = self.session.declare_queryable(  # a thread of its own: the snapshot takes a while
            self.keys.agent_stats(self.host_id), self._on_stats_query
        )

    def close(self) -> None:
        """Withdraw tokens and undeclare everything (clean shutdown)."""
        for sub in self._subs.values():
            _undeclare(sub.subscriber)
        self._subs.clear()
        for links in self._links.values():
            links.reads.clear()
            for ent in (links.queryable, links.token, links.publisher):
                _undeclare(ent)
            links.queryable = links.token = links.publisher = None
        _undeclare(self._stats_q)
        self._stats_q = None

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def run(self, *, max_wall_s: float | None = None) -> None:
        """The control loop: commands, engine step, publish; sleeps to the next tick."""
        deadline = None if max_wall_s is None else time.monotonic() + max_wall_s
        vehicles = list(self.vehicles.values())
        # what exists now (vehicles, Zenoh entities, imports) lives as long as the host: keep full
        # collections from walking it again (measured with 1000 vehicles: ~20 ms pauses of the
        # control loop every ~3.5 s without this, none with it)
        gc.freeze()
        while not self._stop.is_set():
            start = time.monotonic()
            if deadline is not None and start > deadline:
                break
            self._apply_commands()
            now = time.time_ns()
            with self._lock:
                self._drain(start)
                # each state goes out as soon as its mission's tick computed it (not after every
                # mission's), and to this host's readers of its key at once
                due_ns = advance(
                    vehicles, now, start, self.cfg, self.stats.engine, partial(self._publish_state_of, now, start)
                )
            busy = time.monotonic() - start
            self.stats.loop_iterations += 1
            self.stats.max_loop_busy_s = max(self.stats.max_loop_busy_s, busy)
            self._wake.wait(_sleep_s(due_ns, time.time_ns()))
            self._wake.clear()

    # -- subscriptions follow the assignment -----------------------------------------------
    def _sync_subscriptions(self, v: Vehicle) -> None:
        """Make the keys ``v`` reads those of its assignment; declare a key's subscriber when
        its first reader comes, undeclare it when its last one goes."""
        links = self._links[v.uav_id]
        want: dict[str, str] = {}
        if v.mission is not None:
            for nb in v.mission.neighbour_ids:
                want[self.keys.uav_state(nb)] = nb
            want[self.keys.target_state(v.mission.target_id)] = "target"
        for key in [k for k in links.reads if k not in want]:
            del links.reads[key]
            sub = self._subs[key]
            sub.readers = [r for r in sub.readers if r is not v]
            if not sub.readers:
                _undeclare(self._subs.pop(key).subscriber)
        for key, who in want.items():
            if key in links.reads:
                continue
            links.reads[key] = who
            if key in self._subs:
                self._subs[key].readers.append(v)
            else:
                ring: zenoh.handlers.RingChannel[zenoh.Sample] = zenoh.handlers.RingChannel(SUBSCRIBER_QUEUE)
                # samples from other sessions only: this host's own states reach their readers directly
                zsub = self.session.declare_subscriber(key, ring, allowed_origin=zenoh.Locality.REMOTE)
                self._subs[key] = _Subscription(zsub, who, [v])

    def _drain(self, mono_s: float) -> None:
        """Take every queued sample from the host's subscriptions (loop thread only).

        Subscriptions use Zenoh ring channels (bounded, oldest dropped), so delivery never
        runs Python on Zenoh's threads and never blocks them; each sample is decoded and
        validated once here, then counted by and kept (the newest per source) for every vehicle
        that reads its key.
        """
        for key, sub in self._subs.items():
            who, readers = sub.who, sub.readers
            while (sample := sub.subscriber.try_recv()) is not None:
                got = self._decode(who, sample.payload.to_bytes(), mono_s, readers)
                if got is None:
                    continue  # implausible: ignored, counted
                for v in readers:
                    self._take(v, key, who, got)

    def _decode(self, who: str, data: bytes, mono_s: float, readers: list[Vehicle]) -> Sample | DecodeError | None:
        """The sample in a payload from ``who`` (a neighbour's id or "target"), or why it is not one
        (None: an implausible neighbour state, counted in :attr:`plausible`)."""
        try:
            if who == "target":
                t = decode(data, TargetState)
                return Sample(t.x_m, t.y_m, t.vx_mps, t.vy_mps, t.t_s, t.seq, mono_s)
            u = decode(data, UavState)
            if u.uav_id != who:
                raise DecodeError(f"uav_id {u.uav_id!r} does not match its key")
            # one state as a batch: the judge's usual case runs compiled there (protocol.plausible)
            if self.plausible.check_many((u,), mono_s, _BY_MISSION_NONE, neighbour_limits(readers)):
                return None
            self.latency_ns.append(time.time_ns() - u.stamp_ns)
            return Sample(u.x_m, u.y_m, u.vx_mps, u.vy_mps, u.t_s, u.seq, mono_s)
        except DecodeError as e:
            return e

    def _take(self, v: Vehicle, key: str, who: str, s: Sample | DecodeError) -> None:
        if isinstance(s, DecodeError):
            self.malformed.record(f"{v.uav_id}<-{key}", s.reason)
            return
        v.received[key] += 1
        if who == "target":
            if v.target is None or s.t_s >= v.target.t_s:
                v.target = s
        else:
            old = v.neighbours.get(who)
            if old is None or s.t_s >= old.t_s:
                v.neighbours[who] = s

    # -- commands ---------------------------------------------------------------------------
    def _on_query_for(self, uid: str) -> Any:
        def on_query(query: zenoh.Query) -> None:
            payload = query.payload
            if payload is None:
                self.malformed.record(f"{uid}<-cmd", "query without payload")
                query.reply_err(b"command query needs a JSON Command payload")
                return
            try:
                cmd = decode(payload.to_bytes(), Command, max_bytes=MAX_COMMAND_BYTES)
            except DecodeError as e:
                self.malformed.record(f"{uid}<-cmd", e.reason)
                query.reply_err(f"malformed command: {e.reason}".encode())
                return
            self._commands.append((uid, query, cmd))
            self._wake.set()

        return on_query

    def _apply_commands(self) -> None:
        reassigned = False
        while self._commands:
            uid, query, cmd = self._commands.popleft()
            v = self.vehicles[uid]
            links = self._links[uid]
            reply = links.replies.get(cmd.command_id)
            if reply is None:
                now = time.time_ns()
                with self._lock:
                    ok, reason = v.handle(cmd, now, dt_s=self.cfg.control_dt_s)
                self.stats.commands += 1
                self.stats.refused += not ok
                if ok and cmd.op in ("assign", "release", "abort"):
                    self._sync_subscriptions(v)
                    reassigned = True
                reply = CommandReply(
                    command_id=cmd.command_id,
                    uav_id=uid,
                    ok=ok,
                    reason=reason,
                    stamp_ns=now,
                    t_s=v.mission_time(now),
                    mode=v.mode,  # type: ignore[arg-type]
                )
                links.replies[cmd.command_id] = reply
                while len(links.replies) > REPLY_MEMORY:
                    links.replies.popitem(last=False)
                if not ok:
                    log.info("%s refused %s: %s", uid, cmd.op, reason)
            try:
                query.reply(query.key_expr, encode(reply), encoding=ENCODING)
            except zenoh.ZError as e:  # the querier went away: nothing to tell
                log.debug("reply to %s failed: %s", uid, e)
            del query
        if reassigned:  # the new assignments (parameters, subscriptions) live as long as the missions
            gc.freeze()

    # -- state out --------------------------------------------------------------------------
    def state_of(self, v: Vehicle, now_ns: int) -> UavState:
        """The UavState message of a vehicle (DESIGN §4); takes the vehicle's next seq.

        Built from the vehicle's template holding what changes only with its mode or mission
        (:attr:`~uav_agent.vehicle.Vehicle.state_template`; ``msgspec.structs.replace`` of the
        rest: 0.45 µs against 1.7 µs for the keyword constructor, 2026-12-18), equal to the message
        built field by field. Reads only the vehicle."""
        vx, vy = _ground_velocity(v)
        v.seq += 1
        m = v.mission
        key = (v.mode, m.mission_id if m else None, m.slot if m else None, v.altitude_m)
        held = v.state_template
        if held is None or held[0] != key:
            base = UavState(
                uav_id=v.uav_id, seq=0, t_s=0.0, stamp_ns=0, x_m=0.0, y_m=0.0, z_m=key[3], heading_rad=0.0,
                airspeed_mps=0.0, turn_rate_radps=0.0, vx_mps=0.0, vy_mps=0.0,
                mode=key[0], mission_id=key[1], slot=key[2],  # type: ignore[arg-type]
            )  # fmt: skip
            v.state_template = (key, base)
        else:
            base = held[1]
        tracking = key[0] == "tracking"
        return msgspec.structs.replace(
            base,
            seq=v.seq - 1,
            t_s=v.t_s,
            stamp_ns=now_ns,
            x_m=v.x_m,
            y_m=v.y_m,
            heading_rad=v.heading_rad,
            airspeed_mps=0.0 if v.parked else v.airspeed_mps,
            turn_rate_radps=0.0 if v.parked else v.turn_rate_radps,
            vx_mps=vx,
            vy_mps=vy,
            degraded=v.degraded,
            estimate_x_mps=v.estimate_mps[0],
            estimate_y_mps=v.estimate_mps[1],
            range_m=v.range_m if tracking else None,
            bearing_rad=v.bearing_rad if tracking else None,
        )

    def _publish_state_of(self, now_ns: int, mono_s: float, v: Vehicle) -> None:
        """Publish ``v``'s state; once it is out, hand it to this host's vehicles that read its key."""
        state = self.state_of(v, now_ns)
        if not self._publish(state):
            return
        links = self._links[v.uav_id]
        sub = self._subs.get(links.state_key)
        if sub is None:
            return
        sample = Sample(state.x_m, state.y_m, state.vx_mps, state.vy_mps, state.t_s, state.seq, mono_s)
        self.plausible.accept_state(v.uav_id, state, mono_s)  # the baseline a remote claim is judged against
        self.latency_ns.append(time.time_ns() - now_ns)
        for r in sub.readers:
            self._take(r, links.state_key, sub.who, sample)

    def _publish(self, state: UavState) -> bool:
        try:
            self._links[state.uav_id].publisher.put(encode(state))
        except (ValueError, zenoh.ZError) as e:
            self.stats.publish_errors += 1
            log.warning("state of %s not published: %s", state.uav_id, e)
            return False
        self.stats.published += 1
        return True

    # -- diagnostics ------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Counters as JSON-ready data (the stats queryable's reply)."""
        with self._lock:
            per = {
                uid: {
                    "mode": v.mode,
                    "degraded": v.degraded,
                    "received": dict(v.received),
                    "subscriptions": sorted(self._links[uid].reads),
                    "seq": v.seq,
                    "t_s": v.t_s,
                    "spacing_error_rad": None if v.spacing_error_rad != v.spacing_error_rad else v.spacing_error_rad,
                }
                for uid, v in self.vehicles.items()
            }
        e = self.stats.engine
        lat = sorted(self.latency_ns)
        return {
            "latency_ms": {
                "samples": len(lat),
                "p50": lat[len(lat) // 2] * 1e-6 if lat else None,
                "p99": lat[min(len(lat) - 1, int(len(lat) * 0.99))] * 1e-6 if lat else None,
            },
            "host_id": self.host_id,
            "vehicles": per,
            "malformed": {"total": self.malformed.total, "by_source": self.malformed.counts()},
            "implausible": dict(self.plausible.quarantined),
            "published": self.stats.published,
            "publish_errors": self.stats.publish_errors,
            "commands": self.stats.commands,
            "refused": self.stats.refused,
            "ticks": e.ticks,
            "missed_ticks": e.missed_ticks,
            "skipped_ticks": e.skipped_ticks,
            "loop_iterations": self.stats.loop_iterations,
            "max_loop_busy_s": self.stats.max_loop_busy_s,
        }

    def _on_stats_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.snapshot()).encode(), encoding=ENCODING)


def _sleep_s(due_ns: int, now_ns: int) -> float:
    """Wall seconds from ``now_ns`` until just after ``due_ns``, the earliest thing due (what
    :func:`~uav_agent.engine.advance` returned), bounded to [0, 50 ms].

    The wait ends :data:`WAKE_MARGIN_S` after it is due: a timed wait may return a little early, and a
    pass that finds nothing due is wasted (measured with 1000 vehicles: 1.8 passes per tick without
    the margin)."""
    best = (due_ns + QUIET_EARLY_NS - now_ns) * 1e-9
    return min(0.05, best + WAKE_MARGIN_S) if best > 0.0 else 0.0


def _ground_velocity(v: Vehicle) -> tuple[float, float]:
    import math

    if v.parked:
        return 0.0, 0.0
    return (
        v.airspeed_mps * math.cos(v.heading_rad) + v.wind_mps[0],
        v.airspeed_mps * math.sin(v.heading_rad) + v.wind_mps[1],
    )


def _undeclare(entity: Any) -> None:
    if entity is None:
        return
    with contextlib.suppress(zenoh.ZError):
        entity.undeclare()
