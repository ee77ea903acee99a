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
* States: ONE wildcard subscriber on ``keys.all_uav_states`` with a callback; each payload is
  decoded with :func:`protocol.decode`; a payload that does not decode, or whose ``uav_id``
  differs from its key, is counted in a :class:`~protocol.MalformedCounter` and dropped (never
  fatal). With ``subscribe_states=False`` there is no state subscriber: the ground station gets
  states from its storage worker instead, decoded once (:mod:`server.ingest.relay`).
* Liveliness: ``session.liveliness().declare_subscriber(keys.all_alive_uavs, cb,
  history=True)``: tokens that exist already are reported at once, later ones as they
  appear (PUT) and go (DELETE).

Both subscriber callbacks run on Zenoh's threads. They decode and call the registered
callbacks, which must hand the data over through a queue (:class:`server.fleet.inbox.BusInbox`).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Iterator
from typing import Any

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
    UavState,
    decode,
    encode,
    has_match,
)
from protocol.command_client import zenoh_attempt
from server.bus.base import BusError, CallbackList, LivelinessCallback, Registration, StateCallback

__all__ = ["ZenohBus", "decode_state_sample"]

log = logging.getLogger("skyring.server.bus")


class ZenohBus:
    """:class:`~server.bus.base.Bus` on an open ``zenoh.Session`` (the caller owns and closes the session).

    ``keys``: the key prefix. ``malformed``: where bad state payloads are counted (a new
    counter by default; see :attr:`malformed`). Declares its three entities at construction;
    :meth:`close` (or leaving the ``with`` block) undeclares them.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        malformed: MalformedCounter | None = None,
        subscribe_states: bool = True,
    ) -> None:
        self.session = session
        self.keys = keys
        self.malformed = malformed if malformed is not None else MalformedCounter()
        self._states = CallbackList("state")
        self._liveliness = CallbackList("liveliness")
        self._alive_lock = threading.Lock()
        self._alive: set[str] = set()
        self._closed = False
        self._events_pub = session.declare_publisher(
            keys.gcs_events, encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._state_sub: zenoh.Subscriber[None] | None = None
        if subscribe_states:
            self._state_sub = session.declare_subscriber(keys.all_uav_states, self._on_state_sample)
        self._alive_sub = session.liveliness().declare_subscriber(
            keys.all_alive_uavs, self._on_alive_sample, history=True
        )

    # -- commands ---------------------------------------------------------------------------
    def send_command(self, uav_id: str, command: Command, timeout_s: float) -> CommandReply | BusError:
        """One ``get`` on the UAV's command key (:func:`protocol.command_client.zenoh_attempt`)."""
        return zenoh_attempt(self.session, self.keys, uav_id, command, timeout_s)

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
        """``callback(state)`` on Zenoh's thread for every valid state from now on (never called
        with ``subscribe_states=False``)."""
        return self._states.add(callback)

    @contextlib.contextmanager
    def hearing_states(self) -> Iterator[None]:
        """A state subscriber of its own for the duration of the block, when the bus has none
        (``subscribe_states=False``): the ground station's restart recovery hears the fleet at once
        instead of waiting for its storage worker to start relaying (a no-op otherwise)."""
        if self._state_sub is not None:
            yield
            return
        sub = self.session.declare_subscriber(self.keys.all_uav_states, self._on_state_sample)
        try:
            yield
        finally:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()  # type: ignore[no-untyped-call]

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

    def _on_state_sample(self, sample: zenoh.Sample) -> None:
        state = decode_state_sample(sample, self.keys, self.malformed)
        if state is not None:
            self._states.call(state)

    def _on_alive_sample(self, sample: zenoh.Sample) -> None:
        uav_id = self.keys.parse_alive_uav(sample.key_expr)
        if uav_id is None:
            self.malformed.record(str(sample.key_expr), "liveliness token key is not an alive-uav key")
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._alive_lock:
            if alive:
                self._alive.add(uav_id)
            else:
                self._alive.discard(uav_id)
            self._liveliness.call(uav_id, alive)

    # -- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare the publisher and both subscribers (idempotent); the session stays open."""
        if self._closed:
            return
        self._closed = True
        entities: list[Any] = [self._alive_sub, self._state_sub, self._events_pub]
        for entity in entities:
            if entity is None:
                continue
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()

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
