"""The real :class:`~server.bus.base.Bus` over one Zenoh session (DESIGN §4, docs/wire.md §5–§7).

* Commands: one attempt of the shared command client (:func:`protocol.command_client.zenoh_attempt`),
  ``session.get(keys.uav_cmd(uav_id), payload=encode(cmd), encoding=ENCODING, timeout=timeout_s)``;
  the first reply wins. An ``ok`` reply is decoded as a
  :class:`~protocol.CommandReply` and must echo the command's ``command_id`` and the UAV's id;
  an error reply (the agent could not decode the command) and no reply at all are
  :class:`~server.bus.base.BusError`. When nothing answers, Zenoh ends the get at once when no
  queryable matches and at the timeout otherwise; the reason tells the two apart by the time
  taken.
* Events: one publisher on ``keys.gcs_events`` declared with encoding ``application/json``
  and congestion control BLOCK.
* States: by default a :class:`ZenohStates` of its own, ONE wildcard subscriber on
  ``keys.all_uav_states`` with a callback; each payload is decoded with :func:`protocol.decode`;
  a payload that does not decode, or whose ``uav_id`` differs from its key, is counted in a
  :class:`~protocol.MalformedCounter` and dropped (never fatal). Given ``states=`` (another
  :class:`~server.bus.base.StateSource`: the ground station's ingest, :mod:`server.ingest.source`)
  the bus declares no state subscriber and its state registrations are that source's.
* Liveliness: ``session.liveliness().declare_subscriber(keys.all_alive_uavs, cb,
  history=True)``: tokens that exist already are reported at once, later ones as they
  appear (PUT) and go (DELETE).
* The router link (``router_required=True``: the session is a client of a separate router,
  :mod:`server.bus.router_link`): when the router goes, Zenoh drops every token learnt through it
  and reports a DELETE for each. Such a DELETE is no news of the fleet: one that arrives with
  ``session.info.routers_zid()`` empty is counted and not reported; one that arrives while the
  router still looks connected is held by the :class:`~server.bus.router_link.RouterWatch` and
  reported only once the link has stayed up for its hold time (the UAV stays alive as far as the
  bus says until then). :meth:`ZenohBus.poll_router` (the owner's periodic call) observes the
  link and releases the DELETEs confirmed; when the link returns, a ``liveliness().get`` on a
  thread of its own re-reads the tokens (:meth:`ZenohBus.resync`): each one present is reported
  alive again. A UAV whose token went during the outage is judged by its silence (the fleet
  registry). Without ``router_required`` every DELETE is reported at once.
* Target states: one wildcard subscriber on ``keys.all_target_states`` (the targets' measured
  tracks); decoded and checked against the key like the UAV states, malformed ones counted.
* Command replies that do not decode are counted in ``malformed`` too (the command fails as before).

The subscriber callbacks run on Zenoh's threads. They decode and call the registered
callbacks, which must hand the data over through a queue (:class:`server.fleet.inbox.BusInbox`).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time

import zenoh

from protocol import (
    ENCODING,
    Command,
    CommandReply,
    DecodeError,
    EncodeError,
    GcsEvent,
    Keys,
    MalformedCounter,
    TargetState,
    UavState,
    decode,
    encode,
    has_match,
)
from protocol.command_client import MALFORMED_REPLY, zenoh_attempt
from server.bus.base import (
    BusError,
    CallbackList,
    LivelinessCallback,
    Registration,
    StateCallback,
    StateCallbacks,
    StatesCallback,
    StateSource,
    TargetStateCallback,
)
from server.bus.router_link import RouterLinkState, RouterWatch

__all__ = ["ZenohBus", "ZenohStates", "decode_state_sample"]

log = logging.getLogger("skyring.server.bus")


class ZenohStates:
    """:class:`~server.bus.base.StateSource` over one wildcard state subscriber of its own on
    ``session`` (module docstring); bad payloads are counted in ``malformed``. :meth:`close` (or
    leaving the ``with`` block) undeclares it; the caller owns the session."""

    def __init__(self, session: zenoh.Session, keys: Keys, malformed: MalformedCounter) -> None:
        self.keys = keys
        self.malformed = malformed
        self._callbacks = StateCallbacks()
        self._sub: zenoh.Subscriber[None] | None = session.declare_subscriber(keys.all_uav_states, self._on_sample)

    def on_state(self, callback: StateCallback) -> Registration:
        """``callback(state)`` on Zenoh's thread for every valid state from now on."""
        return self._callbacks.on_state(callback)

    def on_states(self, callback: StatesCallback) -> Registration:
        """``callback(states)`` on Zenoh's thread; each sample is its own batch of one."""
        return self._callbacks.on_states(callback)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        state = decode_state_sample(sample, self.keys, self.malformed)
        if state is not None:
            self._callbacks.deliver((state,))

    def close(self) -> None:
        """Undeclare the subscriber (idempotent; quiet once the session is closed)."""
        sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()  # type: ignore[no-untyped-call]

    def __enter__(self) -> ZenohStates:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ZenohBus:
    """:class:`~server.bus.base.Bus` on an open ``zenoh.Session`` (the caller owns and closes the session).

    ``keys``: the key prefix. ``malformed``: where bad payloads are counted (a new counter by
    default; see :attr:`malformed`). ``states``: where states come from (default: a
    :class:`ZenohStates` of its own on ``session``, counting into ``malformed``).
    ``router_required``: the session is a client of a separate router (module docstring; False:
    it runs the router, and its link is always ok). Declares its entities at construction;
    :meth:`close` (or leaving the ``with`` block) undeclares them.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        malformed: MalformedCounter | None = None,
        states: StateSource | None = None,
        router_required: bool = False,
    ) -> None:
        self.session = session
        self.keys = keys
        self.malformed = malformed if malformed is not None else MalformedCounter()
        self._liveliness = CallbackList("liveliness")
        self._alive_lock = threading.Lock()
        self._alive: set[str] = set()
        self._closed = False
        self._router = RouterWatch(required=router_required, now_mono_s=time.monotonic())
        self._resync: threading.Thread | None = None
        self._events_pub = session.declare_publisher(
            keys.gcs_events, encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._own_states: ZenohStates | None = None
        if states is None:
            states = self._own_states = ZenohStates(session, keys, self.malformed)
        self._states: StateSource = states
        self._alive_sub = session.liveliness().declare_subscriber(
            keys.all_alive_uavs, self._on_alive_sample, history=True
        )
        self._targets = CallbackList("target state")
        self._target_sub = session.declare_subscriber(keys.all_target_states, self._on_target_sample)

    # -- commands ---------------------------------------------------------------------------
    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        """One ``get`` on the UAV's command key (:func:`protocol.command_client.zenoh_attempt`); a reply
        that does not decode is also counted in :attr:`malformed` (under the command key)."""
        result = zenoh_attempt(self.session, self.keys, uav_id, command, timeout_s)
        if isinstance(result, BusError) and result.reason.startswith(MALFORMED_REPLY):
            self.malformed.record(self.keys.uav_cmd(uav_id), result.reason)
        return result

    # -- events -----------------------------------------------------------------------------
    def publish_event(self, event: GcsEvent) -> None:
        """Put ``event`` on ``{prefix}/gcs/events``; a bad event or a network error is logged, not raised."""
        try:
            self._events_pub.put(encode(event))
        except EncodeError as e:
            log.error("event %s not published: %s", event.type, e.reason)
        except zenoh.ZError as e:
            log.warning("event %s not published: %s", event.type, e)

    def has_event_subscribers(self) -> bool:
        """Whether some subscriber matches ``{prefix}/gcs/events`` now (:func:`protocol.has_match`)."""
        return has_match(self._events_pub)

    # -- callbacks --------------------------------------------------------------------------
    def on_state(self, callback: StateCallback) -> Registration:
        """``callback(state)`` for every valid state from now on (on the state source's thread)."""
        return self._states.on_state(callback)

    def on_states(self, callback: StatesCallback) -> Registration:
        """``callback(states)`` for every batch of valid states from now on (on the state source's thread)."""
        return self._states.on_states(callback)

    def on_liveliness(self, callback: LivelinessCallback) -> Registration:
        """``callback(uav_id, alive)``: first for every UAV alive now, then for every change."""
        with self._alive_lock:  # no change can slip between the replay and the registration
            for uav_id in sorted(self._alive):
                try:
                    callback(uav_id, True)
                except Exception:
                    log.exception("liveliness callback failed")
            return self._liveliness.add(callback)

    def alive(self) -> set[str]:
        """UAV ids whose liveliness token exists now (as last reported)."""
        with self._alive_lock:
            return set(self._alive)

    def on_target_state(self, callback: TargetStateCallback) -> Registration:
        return self._targets.add(callback)

    def _on_target_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            state = decode(sample.payload.to_bytes(), TargetState)
            if self.keys.parse_target_state(key) != state.target_id:
                raise DecodeError(f"target_id {state.target_id!r} does not match its key")
        except DecodeError as e:
            self.malformed.record(key, e.reason)
            return
        self._targets.call(state)

    def _on_alive_sample(self, sample: zenoh.Sample) -> None:
        uav_id = self.keys.parse_alive_uav(sample.key_expr)
        if uav_id is None:
            self.malformed.record(str(sample.key_expr), "liveliness token key is not an alive-uav key")
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        if self._router.state.required:  # deployed: a DELETE may be the router's going (module docstring)
            if alive:
                self._router.revived(uav_id)
            elif not self._router_connected():
                self._router.unheeded()
                log.debug("liveliness DELETE of %s while no router is connected: not taken as a loss", uav_id)
                return
            else:
                self._router.hold(uav_id, time.monotonic())
                return
        self._report_alive(uav_id, alive)

    def _report_alive(self, uav_id: str, alive: bool) -> None:
        with self._alive_lock:
            if alive:
                self._alive.add(uav_id)
            else:
                self._alive.discard(uav_id)
            self._liveliness.call(uav_id, alive)

    # -- router link --------------------------------------------------------------------------
    def _router_connected(self) -> bool:
        if not self._router.state.required:
            return True
        try:
            return bool(self.session.info.routers_zid())
        except zenoh.ZError:  # a closed session reaches nothing
            return False

    def poll_router(self, now_mono_s: float | None = None) -> RouterLinkState:
        """Observe the router link now (call it periodically from one thread; the station does every
        tick, 10 Hz): report the held DELETEs it confirms; when it has just come back, re-read the
        liveliness tokens on a thread of its own (:meth:`resync`)."""
        now = time.monotonic() if now_mono_s is None else now_mono_s
        came_back = self._router.observe(self._router_connected(), now)
        for uav_id in self._router.confirmed(now):
            self._report_alive(uav_id, False)
        if came_back and not self._closed:
            running = self._resync
            if running is None or not running.is_alive():
                self._resync = threading.Thread(target=self.resync, name="skyring-liveliness-resync", daemon=True)
                self._resync.start()
        return self._router.state

    @property
    def router_link(self) -> RouterLinkState:
        """The router link as of the last :meth:`poll_router` (any thread)."""
        return self._router.state

    @property
    def router_deaf_since_mono_s(self) -> float | None:
        """While the fleet cannot be heard for want of a router: the last time one was seen (else None)."""
        return self._router.deaf_since_mono_s

    def resync(self, timeout_s: float = 2.0) -> set[str] | None:
        """Re-read the liveliness tokens (``liveliness().get``) and report each one present as alive
        (a sign of life, also for a UAV the bus already had); the ids present, or None if the get
        failed. A token missing from the answer is not reported as gone: a restarted router may not
        have heard from every agent host yet."""
        present: set[str] = set()
        try:
            for reply in self.session.liveliness().get(self.keys.all_alive_uavs, timeout=timeout_s):
                if reply.ok is not None and (uav_id := self.keys.parse_alive_uav(reply.ok.key_expr)) is not None:
                    present.add(uav_id)
        except zenoh.ZError as e:
            log.warning("liveliness tokens not re-read after the router returned: %s", e)
            return None
        with self._alive_lock:
            self._alive |= present
            for uav_id in sorted(present):
                self._liveliness.call(uav_id, True)
        log.info("router link back: %d liveliness token(s) re-read", len(present))
        return present

    # -- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare the publisher and the subscribers (idempotent); the session, and a ``states``
        source given to it, stay open."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(zenoh.ZError):
            self._alive_sub.undeclare()  # type: ignore[no-untyped-call]
        with contextlib.suppress(zenoh.ZError):
            self._target_sub.undeclare()  # type: ignore[no-untyped-call]
        if self._own_states is not None:
            self._own_states.close()
        with contextlib.suppress(zenoh.ZError):
            self._events_pub.undeclare()  # type: ignore[no-untyped-call]

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def decode_state_sample(sample: zenoh.Sample, keys: Keys, malformed: MalformedCounter) -> UavState | None:
    """The UavState in a sample of ``{prefix}/uav/{id}/state``, or None after counting it as malformed
    (not a valid state, or a ``uav_id`` that is not its key's)."""
    key = str(sample.key_expr)
    try:
        state = decode(sample.payload.to_bytes(), UavState)
        if key != f"{keys.prefix}/uav/{state.uav_id}/state":  # cheaper than parsing the key; uav_id is valid
            raise DecodeError(f"uav_id {state.uav_id!r} does not match its key")
    except DecodeError as e:
        malformed.record(key, e.reason)
        return None
    return state
