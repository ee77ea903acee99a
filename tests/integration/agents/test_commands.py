"""Agent commands over a real Zenoh queryable: every op acks, invalid ones are refused with the
reason, malformed payloads get an error reply, retries are idempotent, the loop never blocks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol import Command, CommandReply, Keys
from protocol.control import control_params
from protocol.mission import MissionSpec
from protocol.zenoh_config import build_config, free_loopback_port, open_router
from tests.integration.agents.conftest import host_stats
from uav_agent.swarm import Observer, plan_assignments, send_command

pytestmark = pytest.mark.timeout(180)

SPEC = MissionSpec.model_validate(
    {
        "name": "cmd-test",
        "architecture": "chain",
        "ordering": "as_listed",
        "uavs": [
            {"id": "cmd-a", "position_m": [600.0, 0.0], "heading_rad": 1.5},
            {"id": "cmd-b", "position_m": [-600.0, 0.0], "heading_rad": -1.5},
        ],
    }
)


@pytest.fixture
def agent(tmp_path: Path) -> Iterator[tuple[zenoh.Session, Keys, subprocess.Popen[bytes]]]:
    port = free_loopback_port()
    router = open_router(port)
    spec_path = tmp_path / "spec.json"
    spec_path.write_text(SPEC.model_dump_json())
    log = (tmp_path / "agent.log").open("wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skyring.cli",
            "agent",
            "--from-spec",
            str(spec_path),
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--host-id",
            "cmd-host",
        ],
        stdout=subprocess.DEVNULL,
        stderr=log,
        env=dict(os.environ),
    )
    session = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
    keys = Keys()
    obs = Observer(session, keys)
    assert obs.wait_alive(["cmd-a", "cmd-b"], 60.0), (tmp_path / "agent.log").read_text()
    try:
        yield session, keys, proc
        # clean shutdown on SIGTERM: tokens withdrawn at once, exit 0, no traceback
        t_term = time.monotonic()
        proc.terminate()
        assert proc.wait(timeout=10) == 0
        end = time.monotonic() + 3.0
        while time.monotonic() < end and any(obs.alive.get(u) for u in ("cmd-a", "cmd-b")):
            time.sleep(0.02)
        assert not obs.alive.get("cmd-a") and not obs.alive.get("cmd-b")
        assert obs.changed_mono["cmd-a"] - t_term < 3.0
        text = (tmp_path / "agent.log").read_text()
        assert "Traceback" not in text, text
    finally:
        obs.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        log.close()
        session.close()
        router.close()


def _cmd(op: str, cid: str, **kw: Any) -> Command:
    return Command(op=op, command_id=cid, stamp_ns=time.time_ns(), t_s=0.0, **kw)  # type: ignore[arg-type]


def _ok(r: CommandReply | str) -> CommandReply:
    assert isinstance(r, CommandReply), r
    assert r.ok, r.reason
    assert r.reason == ""
    return r


def _refused(r: CommandReply | str, needle: str) -> CommandReply:
    assert isinstance(r, CommandReply), r
    assert not r.ok
    assert needle in r.reason, r.reason
    return r


def test_every_command_round_trips(agent: tuple[zenoh.Session, Keys, subprocess.Popen[bytes]]) -> None:
    session, keys, proc = agent
    send = lambda uid, c: send_command(session, keys, uid, c)  # noqa: E731
    _refused(send("cmd-a", _cmd("start", "s0")), "no mission assigned")
    _refused(send("cmd-a", _cmd("hold", "h0")), "hold needs mode 'tracking'")
    _refused(send("cmd-a", _cmd("abort", "x0")), "no mission to abort")
    cmds = dict(plan_assignments(SPEC, mission_id="m-1", t0_ns=time.time_ns(), time_scale=5.0, target_id="t-1"))
    assert _ok(send("cmd-a", cmds["cmd-a"])).mode == "assigned"
    assert _ok(send("cmd-b", cmds["cmd-b"])).mode == "assigned"
    # a retry with the same command_id gets the first reply, without acting twice
    again = send("cmd-a", cmds["cmd-a"])
    assert isinstance(again, CommandReply) and again.ok and again.mode == "assigned"
    assert _ok(send("cmd-a", _cmd("start", "s1", mission_id="m-1"))).mode == "tracking"
    _refused(send("cmd-a", _cmd("hold", "h1", mission_id="m-2")), "for mission 'm-2' but this UAV flies 'm-1'")
    other = plan_assignments(SPEC, mission_id="m-2", t0_ns=time.time_ns(), time_scale=5.0, target_id="t-1")[0][1]
    _refused(send("cmd-a", other), "busy: tracking mission 'm-1'")
    assert _ok(send("cmd-a", _cmd("hold", "h2"))).mode == "hold"
    assert _ok(send("cmd-a", _cmd("resume", "r1"))).mode == "tracking"
    assert _ok(send("cmd-a", _cmd("return", "rt1"))).mode == "return"
    assert _ok(send("cmd-a", _cmd("release", "rl1"))).mode == "released"
    assert _ok(send("cmd-b", _cmd("abort", "ab1"))).mode == "idle"  # parked, never flew: stays put
    bad_nb = Command(
        op="assign",
        command_id="bad-nb",
        stamp_ns=time.time_ns(),
        t_s=0.0,
        mission_id="m-3",
        slot=0,
        neighbour_ids=("cmd-a",),
        spacing_rad=3.14,
        control=control_params(SPEC),
        t0_ns=time.time_ns(),
        time_scale=1.0,
        target_id="t-1",
    )
    _refused(send("cmd-a", bad_nb), "cannot be its own neighbour")
    # malformed payloads get an error reply with the reason, not a crash
    for payload in (b"not json", b'{"kind": "command", "v": 2, "op": "fly"}', b"{}"):
        replies = list(session.get(keys.uav_cmd("cmd-a"), payload=payload, timeout=2.0))
        assert len(replies) == 1 and replies[0].err is not None
        assert replies[0].err.payload.to_bytes().startswith(b"malformed command: ")
    assert proc.poll() is None
    st = host_stats(session, keys, "cmd-host")
    assert st["malformed"]["total"] >= 3
    assert st["refused"] >= 6


def test_command_flood_does_not_block_the_control_loop(
    agent: tuple[zenoh.Session, Keys, subprocess.Popen[bytes]],
) -> None:
    session, keys, _ = agent
    cmds = dict(plan_assignments(SPEC, mission_id="m-1", t0_ns=time.time_ns(), time_scale=1.0, target_id="t-1"))
    for uid, c in cmds.items():
        _ok(send_command(session, keys, uid, c))
        _ok(send_command(session, keys, uid, _cmd("start", f"start-{uid}")))
    time.sleep(1.0)
    before = host_stats(session, keys, "cmd-host")
    t0 = time.monotonic()
    for i in range(150):
        op = "hold" if i % 2 == 0 else "resume"
        _ok(send_command(session, keys, "cmd-a", _cmd(op, f"flood-{i}")))
    elapsed = time.monotonic() - t0
    # 150 round trips can take less than one 50 ms tick period on a fast run: measure over at
    # least three periods, so "the loop ticked meanwhile" does not depend on the flood's speed
    time.sleep(max(0.0, 0.15 - elapsed))
    after = host_stats(session, keys, "cmd-host")
    print(
        json.dumps(
            {
                "flood_commands": 150,
                "wall_s": round(elapsed, 3),
                "missed_ticks_before": before["missed_ticks"],
                "missed_ticks_after": after["missed_ticks"],
                "ticks": after["ticks"] - before["ticks"],
            }
        )
    )
    assert after["commands"] - before["commands"] == 150
    assert after["ticks"] > before["ticks"]
    assert after["missed_ticks"] - before["missed_ticks"] <= 2  # 20 Hz real time held through 150 round trips


def test_sigint_is_a_clean_stop(tmp_path: Path) -> None:
    port = free_loopback_port()
    router = open_router(port)
    proc = subprocess.Popen(
        [sys.executable, "-m", "skyring.cli", "agent", "--id", "sig-a", "--connect", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    session = zenoh.open(build_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
    obs = Observer(session, Keys())
    try:
        assert obs.wait_alive(["sig-a"], 60.0)
        proc.send_signal(2)  # SIGINT, as Ctrl-C
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0
        assert b"Traceback" not in err
        assert json.loads(err.decode().strip().splitlines()[-1])["host"] == "host-sig-a"
        end = time.monotonic() + 3.0
        while time.monotonic() < end and obs.alive.get("sig-a"):
            time.sleep(0.02)
        assert obs.alive.get("sig-a") is False
    finally:
        obs.close()
        if proc.poll() is None:
            proc.kill()
        session.close()
        router.close()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["agent"], "give --id, --count or --from-spec"),
        (["agent", "--id", "Bad_Id"], "uav id"),
        (["agent", "--count", "0"], "--count must be in 1..100000"),
        (["agent", "--id", "a", "--connect", "nonsense"], "--connect"),
        (["agent", "--id", "a", "--control-hz", "nan"], "--control-hz"),
        (["target", "--id", "t", "--velocity", "1,x"], "--velocity"),
        (["swarm", "--preset", "paper-4uav-ring", "--hosts", "9"], "--hosts must be in 1..4"),
    ],
)
def test_cli_rejects_bad_input_with_one_line(args: list[str], needle: str, tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "skyring.cli", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert needle in proc.stderr
    assert len(proc.stderr.strip().splitlines()) <= 2  # argparse adds its usage line
