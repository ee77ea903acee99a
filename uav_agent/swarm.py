"""A whole formation as local processes, without a ground station (``skyring swarm``).

:class:`Swarm` opens a Zenoh router on a free loopback port (unless given an endpoint),
starts H agent-host processes with the spec's UAVs split among them, waits for every UAV's
liveliness token, starts the target process on the mission clock, assigns the spec to each
UAV through its command queryable and starts it. :class:`Observer` records every published
state; :func:`metrics_from_states` turns them into the ``skyring sim --json`` metrics.

The bus is authenticated by default (``auth=True``, docs/operations.md): a random password
per process (router, this observer ``swarm``, ``target``, ``host-1``..``host-H``) is issued
into the run's private temp folder (:func:`protocol.bus_auth.issue`, files 0600) and each
child gets only the path of its own file (``--credentials``). The ACL lets each host send
only its own UAVs' keys. ``auth=False`` starts the children with ``--insecure-bus``.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from protocol import Command, CommandReply, DecodeError, Keys, UavState, decode
from protocol.bus_auth import Identity, issue, load_credentials
from protocol.clock import check_time_scale
from protocol.command_client import CommandClient, CommandPolicy, UavResult
from protocol.messages import assign_command
from protocol.mission import MissionSpec, layout, slot_order
from protocol.zenoh_config import build_config, free_loopback_port, open_router
from sim_core.formation import plan_formation
from sim_core.metrics import MetricsAccumulator, RunMetrics

__all__ = ["Observer", "Swarm", "SwarmMetrics", "metrics_from_states", "plan_assignments", "send_command"]


class Observer:
    """Records all UAV states and liveliness changes seen on a session (thread-safe)."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.keys = keys
        self.lock = threading.Lock()
        self.states: dict[str, list[UavState]] = defaultdict(list)
        self.alive: dict[str, bool] = {}
        self.changed_mono: dict[str, float] = {}
        self.malformed = 0
        self._sub = session.declare_subscriber(keys.all_uav_states, self._on_state)
        self._live = session.liveliness().declare_subscriber(keys.all_alive_uavs, self._on_alive, history=True)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            st = decode(sample.payload.to_bytes(), UavState)
        except DecodeError:
            with self.lock:
                self.malformed += 1
            return
        with self.lock:
            self.states[st.uav_id].append(st)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        uid = self.keys.parse_alive_uav(sample.key_expr)
        if uid is None:
            return
        with self.lock:
            self.alive[uid] = sample.kind == zenoh.SampleKind.PUT
            self.changed_mono[uid] = time.monotonic()

    def latest(self) -> dict[str, UavState]:
        with self.lock:
            return {k: v[-1] for k, v in self.states.items() if v}

    def wait_alive(self, ids: Sequence[str], timeout_s: float) -> bool:
        """Wait (bounded) until every id has a liveliness token."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                if all(self.alive.get(i) for i in ids):
                    return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        for ent in (self._sub, self._live):
            with contextlib.suppress(zenoh.ZError):
                ent.undeclare()  # type: ignore[no-untyped-call]


def plan_assignments(
    spec: MissionSpec, *, mission_id: str, t0_ns: int, time_scale: float, target_id: str
) -> list[tuple[str, Command]]:
    """One per-UAV assign command (v2) per UAV, in slot order, planned by :func:`sim_core.formation.plan_formation`."""
    now = time.time_ns()
    return [
        (
            plan.uav_id,
            assign_command(
                plan,
                command_id=f"{mission_id}-assign-{plan.uav_id}",
                stamp_ns=now,
                t_s=0.0,
                mission_id=mission_id,
                spec=spec,
                t0_ns=t0_ns,
                time_scale=time_scale,
                target_id=target_id,
            ),
        )
        for plan in plan_formation(*layout(spec))
    ]


def send_command(
    session: zenoh.Session, keys: Keys, uav_id: str, cmd: Command, *, timeout_s: float = 2.0, attempts: int = 3
) -> CommandReply | str:
    """Send a command with retries (same command_id, :mod:`protocol.command_client`); the reply, or why none came."""
    return _reply_or_reason(CommandClient(session, keys, _policy(timeout_s, attempts)).send(uav_id, cmd))


def _policy(timeout_s: float, attempts: int) -> CommandPolicy:
    return CommandPolicy(timeout_s=timeout_s, attempts=attempts, retry_delay_s=0.2)


def _reply_or_reason(result: UavResult) -> CommandReply | str:
    """The agent's reply (an ack or a refusal), else the reason no usable reply came."""
    return result.reply if result.reply is not None else result.reason


@dataclass
class SwarmMetrics:
    """Metrics of a swarm run, computed from the states the agents published."""

    metrics: RunMetrics
    slot_ids: list[str]
    final_radius_m: list[float]
    final_airspeed_mps: list[float]
    estimate_mps: list[tuple[float, float]]
    samples: int
    """Aligned instants used (every UAV had a tracking sample)."""


def metrics_from_states(spec: MissionSpec, states: dict[str, list[UavState]], *, mission_id: str) -> SwarmMetrics:
    """The ``skyring sim --json`` metrics from published states (tracking samples of the mission).

    Agents publish on the same 10 Hz mission-time grid, so samples are aligned on their t_s
    (to the millisecond); only instants where every UAV has a sample are used. Spacing errors
    and gaps are wrapped differences, independent of each agent's bearing representative.
    """
    ids = [spec.uavs[i].id for i in slot_order(spec)]
    rows: list[dict[int, UavState]] = []
    for uid in ids:
        rows.append(
            {
                round(st.t_s * 1000): st
                for st in states.get(uid, [])
                if st.mode == "tracking" and st.mission_id == mission_id and st.range_m is not None and st.t_s >= 0
            }
        )
    common = sorted(set.intersection(*(set(r) for r in rows))) if rows else []
    if not common:
        raise ValueError("no instant at which every UAV published a tracking state")
    acc = MetricsAccumulator(
        (),
        len(ids),
        radius_m=spec.standoff_radius_m,
        architecture=spec.architecture,
        airspeed_limits_mps=(spec.airspeed_min_mps, spec.airspeed_max_mps),
        turn_rate_max_radps=spec.turn_rate_max_radps,
    )
    no_clip = np.zeros(len(ids), dtype=bool)
    for key in common:
        sts = [r[key] for r in rows]
        acc.update(
            key / 1000.0,
            np.array([s.x_m for s in sts]),
            np.array([s.y_m for s in sts]),
            np.array([s.range_m for s in sts], dtype=float),
            np.array([s.bearing_rad for s in sts], dtype=float),
            np.array([s.airspeed_mps for s in sts]),
            np.array([s.turn_rate_radps for s in sts]),
            no_clip,
        )
    last = [r[common[-1]] for r in rows]
    return SwarmMetrics(
        metrics=acc.result(),
        slot_ids=ids,
        final_radius_m=[float(s.range_m or 0.0) for s in last],
        final_airspeed_mps=[s.airspeed_mps for s in last],
        estimate_mps=[(s.estimate_x_mps, s.estimate_y_mps) for s in last],
        samples=len(common),
    )


class Swarm:
    """Router (optional), target and agent-host processes for one spec; a context manager."""

    def __init__(
        self,
        spec: MissionSpec,
        *,
        hosts: int = 2,
        time_scale: float = 10.0,
        connect: str | None = None,
        prefix: str = "skyring",
        agent_args: Sequence[str] = (),
        log_dir: Path | None = None,
        auth: bool = True,
        credentials_dir: Path | None = None,
    ) -> None:
        if not 1 <= hosts <= spec.n_uavs:
            raise ValueError(f"--hosts must be in 1..{spec.n_uavs} (the spec's UAVs), got {hosts}")
        self.spec, self.hosts = spec, hosts
        self.time_scale = check_time_scale(time_scale, name="--time-scale")
        self.keys = Keys(prefix)
        self.connect = connect
        self.agent_args = list(agent_args)
        self.mission_id = f"swarm-{uuid.uuid4().hex[:8]}"
        self.target_id = "target-1"
        self.router: zenoh.Session | None = None
        self.session: zenoh.Session | None = None
        self.observer: Observer | None = None
        self.host_procs: list[subprocess.Popen[bytes]] = []
        self.host_ids: list[list[str]] = []
        self.target_proc: subprocess.Popen[bytes] | None = None
        self.t0_ns = 0
        self._tmp = tempfile.TemporaryDirectory(prefix="skyring-swarm-")
        self.log_dir = log_dir or Path(self._tmp.name)
        self.replies: dict[str, CommandReply | str] = {}
        self.auth = auth
        self.credentials: dict[str, Path] = {}
        if auth:
            self.credentials = self._credentials(credentials_dir)
        elif credentials_dir is not None:
            raise ValueError("a credentials folder needs the bus authenticated")

    def _credentials(self, folder: Path | None) -> dict[str, Path]:
        """User -> credentials file: issued per run into the private temp folder (0700) unless
        ``folder`` holds them (then a given router must know them: ``--connect``)."""
        ids = [u.id for u in self.spec.uavs]
        identities = [
            Identity("router", "router"),
            Identity("swarm", "station"),
            Identity("target", "target", target_ids=(self.target_id,)),
            *(
                Identity(f"host-{h + 1}", "agent", uav_ids=tuple(ids[h :: self.hosts]), host_id=f"host-{h + 1}")
                for h in range(self.hosts)
            ),
        ]
        if folder is None:
            if self.connect is not None:
                raise ValueError("--connect with an authenticated bus needs the router's credentials folder")
            return issue(Path(self._tmp.name) / "bus", identities, keys=self.keys)
        files = {i.user: folder / f"{i.user}.json" for i in identities if i.role != "router"}
        for path in files.values():
            load_credentials(path)  # ValueError: missing, readable by others, malformed
        return files

    def _cred_args(self, user: str) -> list[str]:
        return ["--credentials", str(self.credentials[user])] if self.auth else ["--insecure-bus"]

    @property
    def endpoint(self) -> str:
        assert self.connect is not None
        return self.connect

    def _cli(self) -> list[str]:
        return [sys.executable, "-m", "skyring.cli"]

    def _spawn(self, args: list[str], name: str) -> subprocess.Popen[bytes]:
        log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 (kept open for the child's life)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        return subprocess.Popen([*self._cli(), *args], stdout=log, stderr=subprocess.STDOUT, env=env)

    def start(self, *, ready_timeout_s: float = 60.0, lead_s: float = 1.0) -> None:
        """Bring everything up and start the mission at t0 = now + lead_s (wall)."""
        if self.connect is None:
            port = free_loopback_port()
            self.router = open_router(port, credentials=self.credentials.get("router"))
            self.connect = f"tcp/127.0.0.1:{port}"
        self.session = zenoh.open(
            build_config(mode="peer", connect=[self.endpoint], credentials=self.credentials.get("swarm"))
        )
        self.observer = Observer(self.session, self.keys)
        spec_path = Path(self._tmp.name) / "spec.json"
        spec_path.write_text(self.spec.model_dump_json())
        ids = [u.id for u in self.spec.uavs]
        self.host_ids = [ids[h :: self.hosts] for h in range(self.hosts)]
        for h, group in enumerate(self.host_ids):
            args = [
                "agent",
                "--from-spec",
                str(spec_path),
                "--connect",
                self.endpoint,
                "--prefix",
                self.keys.prefix,
                "--host-id",
                f"host-{h + 1}",
                *self._cred_args(f"host-{h + 1}"),
            ]
            for uid in group:
                args += ["--id", uid]
            self.host_procs.append(self._spawn(args + self.agent_args, f"host-{h + 1}"))
        if not self.observer.wait_alive(ids, ready_timeout_s):
            missing = [i for i in ids if not self.observer.alive.get(i)]
            raise RuntimeError(f"agents not alive after {ready_timeout_s} s: {missing} (logs in {self.log_dir})")
        self.t0_ns = time.time_ns() + int(lead_s * 1e9)
        tgt = self.spec.target
        self.target_proc = self._spawn(
            [
                "target",
                "--id",
                self.target_id,
                "--position",
                f"{tgt.position_m[0]},{tgt.position_m[1]}",
                "--velocity",
                f"{tgt.velocity_mps[0]},{tgt.velocity_mps[1]}",
                "--t0-ns",
                str(self.t0_ns),
                "--time-scale",
                str(self.time_scale),
                "--connect",
                self.endpoint,
                "--prefix",
                self.keys.prefix,
                *self._cred_args("target"),
            ],
            "target",
        )
        cmds = plan_assignments(
            self.spec,
            mission_id=self.mission_id,
            t0_ns=self.t0_ns,
            time_scale=self.time_scale,
            target_id=self.target_id,
        )
        client = CommandClient(self.session, self.keys, _policy(2.0, 3))
        for uid, cmd in cmds:  # one UAV after the other, every assign before any start
            self.replies[uid] = _reply_or_reason(client.send(uid, cmd))
        bad = {u: r for u, r in self.replies.items() if not isinstance(r, CommandReply) or not r.ok}
        if bad:
            raise RuntimeError(f"assignment failed: {bad}")
        for uid, _ in cmds:
            start = Command(
                op="start",
                command_id=f"{self.mission_id}-start-{uid}",
                stamp_ns=time.time_ns(),
                t_s=0.0,
                mission_id=self.mission_id,
            )
            result = client.send(uid, start)
            if not result.ok:
                raise RuntimeError(f"start of {uid} failed: {_reply_or_reason(result)}")

    def mission_time(self) -> float:
        return (time.time_ns() - self.t0_ns) * 1e-9 * self.time_scale

    def run_until(self, t_s: float, *, stop: threading.Event | None = None, tick: Any = None) -> None:
        """Wait until mission time t_s (bounded by the wall time it needs plus 30 s)."""
        wall_end = time.monotonic() + max(0.0, (t_s - self.mission_time()) / self.time_scale) + 30.0
        while self.mission_time() < t_s and time.monotonic() < wall_end:
            if stop is not None and stop.is_set():
                return
            if tick is not None:
                tick()
            time.sleep(0.1)

    def stop(self) -> None:
        """SIGTERM every child, wait (bounded), close sessions and the router."""
        procs = [*self.host_procs, *([self.target_proc] if self.target_proc else [])]
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        if self.observer is not None:
            self.observer.close()
        for s in (self.session, self.router):
            if s is not None:
                s.close()  # type: ignore[no-untyped-call]
        self.session = self.router = None

    def __enter__(self) -> Swarm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self._tmp.cleanup()
