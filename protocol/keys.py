"""Zenoh key expressions of the wire contract (DESIGN §4, docs/wire.md).

All keys live under one configurable prefix (default ``skyring``)::

    {prefix}/uav/{uav_id}/state      agent -> all, UavState, ~10 Hz
    {prefix}/uav/{uav_id}/cmd        queryable on the agent; Command in, CommandReply out
    {prefix}/target/{target_id}/state
    {prefix}/alive/uav/{uav_id}      liveliness token held by the agent
    {prefix}/gcs/events              ground station -> all, GcsEvent
    {prefix}/agent/{host_id}/stats   queryable on an agent host; JSON diagnostics out (not an envelope)

Keys are ``/``-separated, lowercase, with no leading or trailing ``/`` (STYLE). An id is one
chunk matching :data:`ID_PATTERN`, so it can never contain a wildcard (``*``, ``**``) or a
Zenoh special character (``$``, ``?``, ``#``). Builders raise :class:`ValueError` naming
the broken rule; parsers return ``None`` for a key that is not of their shape.
"""

from __future__ import annotations

import re
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import zenoh

__all__ = [
    "DEFAULT_PREFIX",
    "ID_PATTERN",
    "ID_REGEX",
    "Keys",
    "new_mission_id",
    "validate_id",
    "validate_prefix",
]

DEFAULT_PREFIX = "skyring"
ID_REGEX = r"^[a-z0-9][a-z0-9-]{0,62}$"
"""An id: lowercase letters, digits and ``-``, first a letter or digit, 1..63 characters."""
ID_PATTERN = re.compile(ID_REGEX)


def new_mission_id() -> str:
    """A fresh mission id following the id rule: ``m-`` and 12 random hex digits (48 bits of a
    UUID4). The one generator: the formation manager and the store both call it."""
    return f"m-{uuid.uuid4().hex[:12]}"


_MAX_ID_LEN = 63
_MAX_PREFIX_LEN = 200
_ZENOH_SPECIAL = frozenset("*$?#")


def _id_problem(value: object) -> str | None:
    """Why ``value`` is not a valid id, or ``None`` when it is."""
    if not isinstance(value, str):
        return f"must be a str, got {type(value).__name__}"
    if not value:
        return "must not be empty"
    if ID_PATTERN.fullmatch(value) is not None:
        return None
    if len(value) > _MAX_ID_LEN:
        return f"is {len(value)} characters long, at most {_MAX_ID_LEN} are allowed"
    if "/" in value:
        return "must not contain '/' (an id is a single key chunk)"
    if any(c in _ZENOH_SPECIAL for c in value):
        return "must not contain wildcards or Zenoh special characters (* $ ? #)"
    if value != value.lower():
        return "must be lowercase"
    if value.startswith("-"):
        return "must start with a letter or a digit"
    bad = sorted({c for c in value if not ("a" <= c <= "z" or "0" <= c <= "9" or c == "-")})
    return f"contains {''.join(bad)!r}: only lowercase letters, digits and '-' are allowed"


def validate_id(value: str, *, what: str = "id") -> str:
    """Return ``value`` if it matches :data:`ID_PATTERN`, else raise ValueError with the reason.

    ``what`` names the id in the message (``"uav id"``, ``"target id"``).
    """
    problem = _id_problem(value)
    if problem is not None:
        raise ValueError(f"{what} {value!r} {problem} (pattern {ID_REGEX})")
    return value


def validate_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a valid key prefix, else raise ValueError with the reason.

    A prefix is one or more ``/``-separated chunks, each a valid id (so lowercase, no
    wildcards), with no leading or trailing ``/`` and no empty chunk.
    """
    if not isinstance(prefix, str):
        raise ValueError(f"prefix must be a str, got {type(prefix).__name__}")
    if not prefix:
        raise ValueError("prefix must not be empty")
    if len(prefix) > _MAX_PREFIX_LEN:
        raise ValueError(f"prefix is {len(prefix)} characters long, at most {_MAX_PREFIX_LEN} are allowed")
    if prefix.startswith("/") or prefix.endswith("/"):
        raise ValueError(f"prefix {prefix!r} must not start or end with '/'")
    for chunk in prefix.split("/"):
        if not chunk:
            raise ValueError(f"prefix {prefix!r} has an empty chunk ('//')")
        problem = _id_problem(chunk)
        if problem is not None:
            raise ValueError(f"prefix {prefix!r}: chunk {chunk!r} {problem}")
    return prefix


@dataclass(frozen=True, slots=True)
class Keys:
    """Key expressions under one prefix. ``Keys()`` uses :data:`DEFAULT_PREFIX`.

    Builders validate their id argument; ``parse_*`` accept a ``str`` or a ``zenoh.KeyExpr``
    (e.g. ``sample.key_expr``) and return the id, or ``None`` if the key does not match.
    """

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        validate_prefix(self.prefix)

    # --- concrete keys -------------------------------------------------------------------
    def uav_state(self, uav_id: str) -> str:
        """``{prefix}/uav/{uav_id}/state``: where the agent publishes its UavState."""
        return f"{self.prefix}/uav/{validate_id(uav_id, what='uav id')}/state"

    def uav_cmd(self, uav_id: str) -> str:
        """``{prefix}/uav/{uav_id}/cmd``: the agent's command queryable."""
        return f"{self.prefix}/uav/{validate_id(uav_id, what='uav id')}/cmd"

    def target_state(self, target_id: str) -> str:
        """``{prefix}/target/{target_id}/state``: where the target track is published."""
        return f"{self.prefix}/target/{validate_id(target_id, what='target id')}/state"

    def alive_uav(self, uav_id: str) -> str:
        """``{prefix}/alive/uav/{uav_id}``: the agent's liveliness token."""
        return f"{self.prefix}/alive/uav/{validate_id(uav_id, what='uav id')}"

    def agent_stats(self, host_id: str) -> str:
        """``{prefix}/agent/{host_id}/stats``: an agent host's diagnostics queryable (docs/wire.md §1)."""
        return f"{self.prefix}/agent/{validate_id(host_id, what='host id')}/stats"

    @property
    def gcs_events(self) -> str:
        """``{prefix}/gcs/events``: ground-station events to everyone."""
        return f"{self.prefix}/gcs/events"

    # --- wildcards -----------------------------------------------------------------------
    @property
    def all_uav_states(self) -> str:
        """``{prefix}/uav/*/state``: every UAV's state."""
        return f"{self.prefix}/uav/*/state"

    @property
    def all_alive_uavs(self) -> str:
        """``{prefix}/alive/uav/*``: every UAV's liveliness token."""
        return f"{self.prefix}/alive/uav/*"

    @property
    def all_target_states(self) -> str:
        """``{prefix}/target/*/state``: every target track."""
        return f"{self.prefix}/target/*/state"

    # --- parsers -------------------------------------------------------------------------
    def parse_uav_state(self, key: str | zenoh.KeyExpr) -> str | None:
        """The uav id of a ``{prefix}/uav/{id}/state`` key, else ``None``."""
        return self._parse(key, "uav", "state")

    def parse_uav_cmd(self, key: str | zenoh.KeyExpr) -> str | None:
        """The uav id of a ``{prefix}/uav/{id}/cmd`` key, else ``None``."""
        return self._parse(key, "uav", "cmd")

    def parse_target_state(self, key: str | zenoh.KeyExpr) -> str | None:
        """The target id of a ``{prefix}/target/{id}/state`` key, else ``None``."""
        return self._parse(key, "target", "state")

    def parse_alive_uav(self, key: str | zenoh.KeyExpr) -> str | None:
        """The uav id of a ``{prefix}/alive/uav/{id}`` key, else ``None``."""
        text = str(key)
        head = f"{self.prefix}/alive/uav/"
        if not text.startswith(head):
            return None
        uav_id = text[len(head) :]
        return uav_id if ID_PATTERN.fullmatch(uav_id) else None

    def _parse(self, key: str | zenoh.KeyExpr, kind: str, leaf: str) -> str | None:
        text = str(key)
        head = f"{self.prefix}/{kind}/"
        tail = f"/{leaf}"
        if not (text.startswith(head) and text.endswith(tail)) or len(text) <= len(head) + len(tail):
            return None
        ident = text[len(head) : -len(tail)]
        return ident if ID_PATTERN.fullmatch(ident) else None
