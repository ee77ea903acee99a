"""The ground station's own link to a separate Zenoh router (DESIGN §1 "Deployed", docs/operations.md).

Deployed, the station is a client of a router it does not run; everything it hears of the fleet
(states, liveliness tokens) and everything it tells it (commands, events) passes through that
router. While the station has no router it cannot tell a dead UAV from its own dead link: the
liveliness DELETE it gets for every token then, and the silence of every UAV, are no news of the
fleet. :class:`RouterWatch` keeps that link's state from periodic observations (``routers_zid()``
of the session, read by :meth:`ZenohBus.poll_router <server.bus.zenoh_bus.ZenohBus.poll_router>`)
and says when the fleet can be heard again:

* ``linked``: a router is connected now (always True when no router is required: an embedded
  router, or a peer-mode session);
* :attr:`RouterLinkState.hearing`: linked for at least ``rejoin_grace_s`` (default: the agents'
  reconnect period, :data:`protocol.zenoh_config.RECONNECT_RETRY`): a restarted router is reached
  by the station and by each agent host on their own retry schedules, so an agent may come back up
  to one period after the station did; its silence until then is no news either;
* liveliness DELETEs: one that arrives while unlinked is counted (:meth:`RouterWatch.unheeded`) and
  dropped. One that arrives while the link still looks up is *held* (:meth:`RouterWatch.hold`) for
  ``delete_hold_s``: when the router dies, Zenoh deletes the tokens learnt through it, and
  ``routers_zid()`` in that callback has been seen to list the dying router still (zenoh 1.10.2,
  about one run in three). :meth:`RouterWatch.confirmed` passes on a held DELETE once the link has
  stayed up for ``delete_hold_s`` since it arrived; a loss of the link in between drops it
  (counted as unheeded), and the token's reappearance (:meth:`RouterWatch.revived`) cancels it.

Times are monotonic seconds. Pure logic, no I/O, thread-safe: one thread observes, a bus thread
counts unheeded DELETEs, any thread reads :attr:`RouterWatch.state` (a frozen snapshot, replaced whole).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from typing import Final

from protocol.zenoh_config import RECONNECT_RETRY

__all__ = ["DELETE_HOLD_S", "REJOIN_GRACE_S", "RouterLinkState", "RouterWatch"]

REJOIN_GRACE_S: Final = RECONNECT_RETRY["period_max_ms"] / 1000.0
"""Seconds after the station's router link returns before silence counts again (module docstring)."""
DELETE_HOLD_S: Final = 0.5
"""Seconds a liveliness DELETE is held while the router link looks up (module docstring): the delay
added to the detection of a killed agent host when deployed (lost within 3 s all the same)."""


@dataclass(frozen=True)
class RouterLinkState:
    """The station's router link as of the last observation (module docstring)."""

    required: bool
    """Whether the station needs a separate router to reach the fleet (it is a client of one)."""
    linked: bool
    """A router is connected (always True when not required)."""
    hearing: bool
    """Linked for at least the rejoin grace: the fleet's silence and its tokens mean something."""
    changed_mono_s: float
    """When ``linked`` last changed (as observed); -inf before any change."""
    last_linked_mono_s: float
    """The last observation that saw a router (the last sign the link worked)."""
    losses: int
    """How many times the link was seen to go."""
    unheeded_deletes: int
    """Liveliness DELETEs received while unlinked, not taken as news of the fleet."""

    def down_for_s(self, now_mono_s: float) -> float:
        """Seconds since the link went (0 while linked)."""
        return 0.0 if self.linked else max(0.0, now_mono_s - self.changed_mono_s)

    def check(self, now_mono_s: float) -> str:
        """The ``/readyz`` ``router`` check: ``"ok"`` while linked, else how long it has been gone."""
        return "ok" if self.linked else f"no router for {self.down_for_s(now_mono_s):.1f} s"


class RouterWatch:
    """Tracks the station's router link from observations (module docstring).

    ``required``: False when the station runs its own router (every observation is then ignored
    and the link always ok). ``rejoin_grace_s``: seconds linked before :attr:`RouterLinkState.hearing`.
    ``delete_hold_s``: how long a DELETE is held. ``now_mono_s``: the time of construction (the link
    is taken as working then).
    """

    def __init__(
        self,
        *,
        required: bool,
        now_mono_s: float,
        rejoin_grace_s: float = REJOIN_GRACE_S,
        delete_hold_s: float = DELETE_HOLD_S,
    ) -> None:
        for name, v in (("rejoin_grace_s", rejoin_grace_s), ("delete_hold_s", delete_hold_s)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        self.rejoin_grace_s = rejoin_grace_s
        self.delete_hold_s = delete_hold_s
        self._lock = threading.Lock()  # observe() and confirmed() on the owner's thread, the rest on Zenoh's
        self._held: dict[str, tuple[float, int]] = {}  # uav id -> (arrival, losses then)
        self.state = RouterLinkState(required, True, True, -math.inf, now_mono_s, 0, 0)

    def observe(self, linked: bool, now_mono_s: float) -> bool:
        """A router is (``linked``) or is not connected at ``now_mono_s``; True when it just came back."""
        with self._lock:
            s = self.state
            if not s.required:
                return False
            changed = now_mono_s if linked != s.linked else s.changed_mono_s
            self.state = replace(
                s,
                linked=linked,
                hearing=linked and ((s.linked and s.hearing) or now_mono_s - changed >= self.rejoin_grace_s),
                changed_mono_s=changed,
                last_linked_mono_s=now_mono_s if linked else s.last_linked_mono_s,
                losses=s.losses + (s.linked and not linked),
            )
            return linked and not s.linked

    def unheeded(self, n: int = 1) -> None:
        """Count ``n`` liveliness DELETEs not taken as news (they arrived while unlinked)."""
        with self._lock:
            self.state = replace(self.state, unheeded_deletes=self.state.unheeded_deletes + n)

    def hold(self, uav_id: str, now_mono_s: float) -> None:
        """A DELETE of ``uav_id``'s token arrived at ``now_mono_s`` while the link looked up."""
        with self._lock:
            self._held[uav_id] = (now_mono_s, self.state.losses)

    def revived(self, uav_id: str) -> None:
        """``uav_id``'s token is there again: a DELETE held for it is void."""
        with self._lock:
            self._held.pop(uav_id, None)

    def confirmed(self, now_mono_s: float) -> list[str]:
        """The held DELETEs that are news now (the link stayed up ``delete_hold_s`` since each arrived),
        by UAV id; those overtaken by a loss of the link are dropped and counted as unheeded."""
        with self._lock:
            s = self.state
            out, dropped = [], 0
            for uav_id, (at, losses) in list(self._held.items()):
                if losses != s.losses:
                    dropped += 1
                elif s.linked and now_mono_s - at >= self.delete_hold_s:
                    out.append(uav_id)
                else:
                    continue
                del self._held[uav_id]
            if dropped:
                self.state = replace(s, unheeded_deletes=s.unheeded_deletes + dropped)
            return sorted(out)

    @property
    def deaf_since_mono_s(self) -> float | None:
        """While not hearing: the last sign the link worked (None while hearing)."""
        s = self.state
        return None if s.hearing else s.last_linked_mono_s
