"""Bus credentials and the access-control list of a Skyring fleet (DESIGN §4, docs/operations.md).

Every Skyring Zenoh session authenticates with a user name and password (Zenoh 1.x
``transport/auth/usrpwd``) and every listener (the router, and each agent-host or target peer,
which accepts direct links from the other peers) checks them against a dictionary file and
applies one access-control list (``access_control``) whose subjects are those user names::

    role      may send (ingress at whoever receives it)
    agent     put its own UAVs' states, answer their command keys (queryable, reply), hold their
              liveliness tokens, answer its stats key; subscribe to the fleet's keys
    target    put its own target's state
    station   query every command and stats key, put GCS events; subscribe to the fleet's keys
    storage   subscribe to UAV states
    router    (a peer's view of its router, by ZID) relay everything under the prefix

Anyone else is refused at the handshake; an identity sending outside its rules is dropped by
the receiver's ACL. Peers see links they opened themselves (to the router, to another peer
learned by gossip) without a user name, so every identity also gets a fixed Zenoh ID and is a
subject by ``zids`` as well (a peer accepts a link only after usrpwd, so a forged ZID needs a
valid password first).

Every listener also sends the fleet's state streams (UAV and target states) toward the agent hosts
and targets with congestion control DROP instead of the publishers' BLOCK (:func:`qos_for`, a
``qos/network`` overwrite on egress, matched by those identities' ZIDs; docs/wire.md §5): a host
that stops reading (frozen, partitioned, overloaded) then loses states meant for it, which it
could not use anyway, instead of making the router wait on its full queue and stall every other
sender's states behind it. The storage worker and the station keep BLOCK (nothing is lost on the
way to the store). Replicas sharing one identity have no ZID, so states toward them stay BLOCK.

Files (all written 0600 in a 0700 directory by :func:`issue`): ``dictionary.txt``
(``user:password`` lines, what listeners check), ``acl.json`` (the ``access_control`` object),
``qos.json`` (the ``qos`` object: its ``network`` overwrites), and one ``<user>.json`` credentials
file per identity: ``{"user", "password", "zid", "dictionary_file", "acl_file", "qos_file"}`` (paths
relative to the file's folder; the last three only for identities that listen).
:func:`load_credentials` refuses a file readable by group or others.

Zenoh 1.x config keys used: ``id``, ``transport/auth/usrpwd/{user,password,dictionary_file}``,
``scouting/gossip/autoconnect_strategy``,
``access_control/{enabled,default_permission,rules[id,messages,flows,permission,key_exprs],
subjects[id,usernames,zids],policies[id,rules,subjects]}``,
``qos/network[id,zids,messages,flows,key_exprs,overwrite/congestion_control]``.
"""

from __future__ import annotations

import json
import os
import secrets
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal, TypeAlias

import zenoh

from protocol.keys import Keys, validate_id

__all__ = [
    "ANY_UAV",
    "ROLES",
    "BusCredentials",
    "Identity",
    "Role",
    "acl_for",
    "apply_credentials",
    "check_private_file",
    "issue",
    "load_credentials",
    "qos_for",
]

Role: TypeAlias = Literal["agent", "target", "station", "storage", "router"]
ROLES: Final[tuple[str, ...]] = ("agent", "target", "station", "storage", "router")
LISTENING_ROLES: Final = frozenset({"agent", "target", "router", "station"})
"""Roles whose sessions may accept links (peers, routers, a station embedding the router), so
their files name the dictionary and the ACL. An embedded router relays the fleet: give it a
``router`` identity, not a ``station`` one (peers check what reaches them by its ZID)."""

ANY_UAV: Final = "*"
"""An agent identity's ``uav_ids`` entry meaning every UAV (see :attr:`Identity.uav_ids`)."""

GOSSIP_AUTOCONNECT: Final = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}
"""``scouting/gossip/autoconnect_strategy`` of an authenticated peer (:func:`apply_credentials`)."""

_FLEET_READ: Final = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
_ALL_MESSAGES: Final = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)


@dataclass(frozen=True)
class Identity:
    """One bus identity: ``user`` (an id, ``[a-z0-9-]``), its ``role`` and the keys it owns."""

    user: str
    role: Role
    uav_ids: tuple[str, ...] = ()
    """UAVs an agent host flies (their state, command and liveliness keys are its own); ``"*"``
    stands for any UAV, for replicas that name their UAVs at start (docker-compose ``--scale``):
    such hosts can no longer be told apart by the ACL (docs/operations.md)."""
    target_ids: tuple[str, ...] = ()
    """Targets a target process publishes."""
    host_id: str | None = None
    """An agent host's id (its stats key ``{prefix}/agent/{host_id}/stats``)."""

    def __post_init__(self) -> None:
        validate_id(self.user, what="bus user")
        if self.role not in ROLES:
            raise ValueError(f"bus role {self.role!r} is not one of {', '.join(ROLES)}")
        for uid in self.uav_ids:
            if uid != ANY_UAV:
                validate_id(uid, what="uav id")
        for tid in self.target_ids:
            validate_id(tid, what="target id")
        if self.host_id is not None:
            validate_id(self.host_id, what="host id")


@dataclass(frozen=True)
class BusCredentials:
    """One process's credentials, as read by :func:`load_credentials`."""

    path: Path
    user: str
    password: str = field(repr=False)
    zid: str | None = None
    dictionary_file: Path | None = None
    acl: dict[str, Any] | None = field(default=None, repr=False)
    qos_network: list[dict[str, Any]] | None = field(default=None, repr=False)
    """The ``qos/network`` overwrites of a listener (:func:`qos_for`), from its ``qos_file``."""


def _zid_for(user: str, salt: str) -> str:
    """A ZID (16 hex digits, never starting with 0) for ``user`` in one issue."""
    import hashlib

    digest = hashlib.sha256(f"{salt}/{user}".encode()).hexdigest()[:16]
    return "1" + digest[1:] if digest[0] == "0" else digest


def _rule(rid: str, messages: Sequence[str], key_exprs: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": ["ingress"],
        "permission": "allow",
        "key_exprs": sorted(set(key_exprs)),
    }


def _ingress_rules(ident: Identity, keys: Keys) -> list[dict[str, Any]]:
    """What ``ident`` may send, as allow rules (ids prefixed with its user)."""
    p, u = keys.prefix, ident.user
    read = _rule(f"{u}-read", _FLEET_READ, [f"{p}/**"])
    if ident.role == "agent":
        uavs = ident.uav_ids  # ids validated by Identity, or "*" (a single-chunk wildcard)
        rules = [
            read,
            _rule(f"{u}-state", ["put"], [f"{p}/uav/{i}/state" for i in uavs]),
            _rule(f"{u}-cmd", ["declare_queryable", "reply"], [f"{p}/uav/{i}/cmd" for i in uavs]),
            _rule(f"{u}-alive", ["liveliness_token"], [f"{p}/alive/uav/{i}" for i in uavs]),
        ]
        if ident.host_id is not None:
            rules.append(_rule(f"{u}-stats", ["declare_queryable", "reply"], [f"{p}/agent/{ident.host_id}/stats"]))
        return [r for r in rules if r["key_exprs"]]
    if ident.role == "target":
        return [
            r
            for r in [_rule(f"{u}-state", ["put"], [keys.target_state(t) for t in ident.target_ids])]
            if r["key_exprs"]
        ]
    if ident.role == "station":
        return [
            read,
            _rule(f"{u}-cmd", ["query"], [f"{p}/uav/*/cmd", f"{p}/agent/*/stats"]),
            _rule(f"{u}-events", ["put"], [keys.gcs_events]),
        ]
    if ident.role == "storage":
        return [_rule(f"{u}-read", ["declare_subscriber"], [keys.all_uav_states])]
    return [_rule(f"{u}-relay", _ALL_MESSAGES, [f"{p}/**"])]  # router


def acl_for(identities: Sequence[Identity], *, keys: Keys, zids: dict[str, str] | None = None) -> dict[str, Any]:
    """The ``access_control`` object for a fleet: default deny, one policy per identity.

    Every identity is a subject by user name; with ``zids`` (user -> ZID) also by ZID (module
    docstring). Egress is allowed for every known identity under the prefix (what it may
    receive), ingress only by its role's rules. Raises ValueError for duplicate users.
    """
    users = [i.user for i in identities]
    if len(set(users)) != len(users):
        raise ValueError(f"duplicate bus users: {sorted({u for u in users if users.count(u) > 1})}")
    rules: list[dict[str, Any]] = [
        {"id": "receive", "messages": list(_ALL_MESSAGES), "flows": ["egress"], "permission": "allow",
         "key_exprs": [f"{keys.prefix}/**"]},
    ]  # fmt: skip
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for ident in identities:
        own = _ingress_rules(ident, keys)
        rules += own
        subject_ids = [f"user-{ident.user}"]
        subjects.append({"id": f"user-{ident.user}", "usernames": [ident.user]})
        if zids is not None and ident.user in zids:
            subject_ids.append(f"zid-{ident.user}")
            subjects.append({"id": f"zid-{ident.user}", "zids": [zids[ident.user]]})
        policies.append({"id": f"policy-{ident.user}", "rules": ["receive", *(r["id"] for r in own)],
                         "subjects": subject_ids})  # fmt: skip
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


STATES_TOWARD_FLEET: Final = "states-toward-fleet"
"""The id of :func:`qos_for`'s overwrite (a config file's own item of that id is kept instead)."""


def qos_for(identities: Sequence[Identity], *, keys: Keys, zids: Mapping[str, str]) -> dict[str, Any]:
    """The ``qos`` object of a fleet's listeners (module docstring): UAV and target state puts sent
    toward the agent and target identities of ``zids`` (user -> ZID) with congestion control DROP.
    No such identity: no overwrite (``{"network": []}``)."""
    fleet = sorted({zids[i.user] for i in identities if i.role in ("agent", "target") and i.user in zids})
    if not fleet:
        return {"network": []}
    item = {
        "id": STATES_TOWARD_FLEET,
        "zids": fleet,
        "messages": ["put"],
        "flows": ["egress"],
        "key_exprs": [keys.all_uav_states, keys.all_target_states],
        "overwrite": {"congestion_control": "drop"},
    }
    return {"network": [item]}


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT


def issue(
    directory: str | Path,
    identities: Sequence[Identity],
    *,
    keys: Keys | None = None,
    fixed_zids: Mapping[str, str] | None = None,
) -> dict[str, Path]:
    """Write a fresh random password per identity into ``directory`` (created 0700).

    ``fixed_zids`` (user -> ZID) pins ZIDs set elsewhere, such as a ``zenohd`` config's ``id``.
    Returns user -> its credentials file. Rewriting a directory rotates every password (the
    old files stop working once the listeners restart). Raises ValueError as :func:`acl_for`.
    """
    keys = keys or Keys()
    folder = Path(directory)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    salt = secrets.token_hex(8)
    # An identity shared by replicas ("*" UAVs) has no ZID of its own (two sessions may not share
    # one), so its peers cannot check its self-opened links: it gets the dictionary, not the ACL.
    shared = {i.user for i in identities if ANY_UAV in i.uav_ids}
    zids = {i.user: _zid_for(i.user, salt) for i in identities if i.user not in shared} | dict(fixed_zids or {})
    acl = acl_for(identities, keys=keys, zids=zids)
    passwords = {i.user: secrets.token_urlsafe(24) for i in identities}
    _write_private(folder / "dictionary.txt", "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    _write_private(folder / "acl.json", json.dumps(acl, indent=1) + "\n")
    _write_private(folder / "qos.json", json.dumps(qos_for(identities, keys=keys, zids=zids), indent=1) + "\n")
    out: dict[str, Path] = {}
    for ident in identities:
        body: dict[str, Any] = {"user": ident.user, "password": passwords[ident.user]}
        if ident.user in zids:
            body["zid"] = zids[ident.user]
        if ident.role in LISTENING_ROLES:
            body["dictionary_file"] = "dictionary.txt"
            body["qos_file"] = "qos.json"
            if ident.user not in shared:
                body["acl_file"] = "acl.json"
        out[ident.user] = folder / f"{ident.user}.json"
        _write_private(out[ident.user], json.dumps(body, indent=1) + "\n")
    return out


def check_private_file(path: str | Path, *, what: str = "credentials file") -> Path:
    """``path`` if it is a regular file that neither group nor others may read or write.

    Raises ValueError in one line otherwise (missing, a folder, or a mode such as 0644).
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        raise ValueError(f"{what} {str(p)!r} does not exist") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{what} {str(p)!r} is not a regular file")
    if st.st_mode & 0o077:
        raise ValueError(f"{what} {str(p)!r} is readable by others (mode {stat.S_IMODE(st.st_mode):04o}): chmod 600 it")
    return p


def load_credentials(path: str | Path, *, acl_file: str | Path | None = None) -> BusCredentials:
    """Read a credentials file written by :func:`issue` (or by hand, same keys).

    ``acl_file`` replaces the file's own. Raises ValueError in one line for a file readable by
    others, bad JSON, a missing user or password, or a referenced file that is missing.
    """
    p = check_private_file(path)
    try:
        body = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"credentials file {str(p)!r} is not JSON: {e}") from None
    if not isinstance(body, dict):
        raise ValueError(f"credentials file {str(p)!r} must hold a JSON object")
    user, password = body.get("user"), body.get("password")
    if not isinstance(user, str) or not isinstance(password, str) or not user or not password:
        raise ValueError(f"credentials file {str(p)!r} needs a non-empty 'user' and 'password'")
    if ":" in user or any(c.isspace() for c in user + password):
        raise ValueError(f"credentials file {str(p)!r}: user and password may hold no ':' or whitespace")
    zid = body.get("zid")
    if zid is not None and not (
        isinstance(zid, str) and 1 <= len(zid) <= 32 and all(c in "0123456789abcdef" for c in zid)
    ):
        raise ValueError(f"credentials file {str(p)!r}: 'zid' must be 1..32 lowercase hex digits")

    def ref(name: str, value: object) -> Path | None:
        if value is None:
            return None
        if not isinstance(value, str | Path):
            raise ValueError(f"credentials file {str(p)!r}: {name!r} must be a path")
        return check_private_file(p.parent / value, what=name.replace("_", " "))

    dictionary = ref("dictionary_file", body.get("dictionary_file"))

    def read_json(path: Path | None, what: str) -> Any:
        if path is None:
            return None
        try:
            return json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{what} file {str(path)!r} is not JSON: {e}") from None

    acl_path = ref("acl_file", acl_file if acl_file is not None else body.get("acl_file"))
    acl = read_json(acl_path, "ACL")
    if acl_path is not None and (not isinstance(acl, dict) or "enabled" not in acl):
        raise ValueError(f"ACL file {str(acl_path)!r} must hold an access_control object")
    qos_path = ref("qos_file", body.get("qos_file"))
    qos = read_json(qos_path, "QoS")
    qos_network = qos.get("network") if isinstance(qos, dict) else None
    if qos_path is not None and (
        not isinstance(qos_network, list) or not all(isinstance(x, dict) for x in qos_network)
    ):
        raise ValueError(f'QoS file {str(qos_path)!r} must hold {{"network": [overwrite, ...]}}')
    return BusCredentials(
        path=p, user=user, password=password, zid=zid, dictionary_file=dictionary, acl=acl, qos_network=qos_network
    )


def apply_credentials(
    config: zenoh.Config, creds: BusCredentials, *, listener: bool = True, own_zid: bool = True
) -> zenoh.Config:
    """Insert ``creds`` into ``config``: user and password; the ZID unless ``own_zid`` is False
    (a second session on the same file); the dictionary, ACL and QoS overwrites when present and
    ``listener`` (a client accepts no links; the overwrites are added after the config's own, except
    one whose id the config already has). Raises ValueError naming the file when Zenoh refuses a
    value (never echoing the password).
    """
    items: list[tuple[str, Any]] = [
        ("transport/auth/usrpwd/user", creds.user),
        ("transport/auth/usrpwd/password", creds.password),
    ]
    if creds.zid is not None and own_zid:
        items.append(("id", creds.zid))
    if creds.dictionary_file is not None and listener:
        items.append(("transport/auth/usrpwd/dictionary_file", str(creds.dictionary_file)))
    if creds.acl is not None and listener:
        items.append(("access_control", creds.acl))
        # Only one of two peers opens their direct link: when both open at once, the link the
        # acceptor checked (user name) and the one it opened (none) clash and one is refused,
        # which can leave a liveliness token unseen for a while.
        items.append(("scouting/gossip/autoconnect_strategy", GOSSIP_AUTOCONNECT))
    if creds.qos_network and listener:
        own = json.loads(config.get_json("qos/network")) or []
        ids = {x.get("id") for x in own if isinstance(x, dict)}
        items.append(("qos/network", own + [x for x in creds.qos_network if x.get("id") not in ids]))
    for key, value in items:
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            reason = (str(e).strip().splitlines() or ["refused"])[0].replace(creds.password, "***")
            raise ValueError(f"credentials file {str(creds.path)!r}: Zenoh refused {key}: {reason}") from None
    return config
