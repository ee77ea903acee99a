"""``skyring demo``: the whole system on this machine, driven through the API as a client would (DESIGN §8).

Starts, as separate processes on loopback: the ground station (``skyring serve``: embedded
Zenoh router, SQLite file), a target and two agent hosts for a preset (default
``paper-4uav-ring``); creates the mission and starts it through the REST API with an operator
token it creates in the store; prints the dashboard URL and the token; tails the mission's
notable events. The bus is authenticated: a random password per process, issued into the run's
private temp folder, each child given only its own file's path (``--insecure-bus`` opts out;
docs/operations.md, bus security). A mission deleted meanwhile (through the API or the console)
is said once; the demo then tails the fleet's link changes. Ctrl-C (or SIGTERM) completes the
mission through the API (if it is still there), then stops the agents, the target and the ground
station, in that order, and exits 0. An API error that repeats is printed once, until the next success.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from skyring.runtime import die_with_parent, fail, on_shutdown, positive_float

NOTABLE = ("mission.", "uav.lost", "uav.joined", "uav.removed", "alert.")
"""Event type prefixes the demo prints as they happen."""


def add_parser(sub: Any, name: str) -> None:
    p = sub.add_parser(name, help="run the ground station, a target and agent hosts for a preset; Ctrl-C stops all")
    p.add_argument("--preset", default="paper-4uav-ring", help="scenario (default paper-4uav-ring)")
    p.add_argument("--port", type=int, default=8000, help="HTTP port of the ground station (default 8000)")
    p.add_argument("--zenoh-port", type=int, default=7447, help="port of the embedded Zenoh router (default 7447)")
    p.add_argument(
        "--database-url", default="sqlite:///var/skyring.db", help="store (default sqlite:///var/skyring.db)"
    )
    p.add_argument("--time-scale", type=positive_float, default=5.0, help="mission seconds per wall second (5)")
    p.add_argument("--hosts", type=int, default=2, help="agent host processes sharing the UAVs (default 2)")
    p.add_argument("--duration", type=positive_float, help="stop by itself after this many wall seconds")
    p.add_argument("--insecure-bus", action="store_true", help="run the Zenoh bus unauthenticated (logs a warning)")


class ApiCallError(RuntimeError):
    """An API call the ground station answered with an error (``status``, e.g. 404)."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


class Demo:
    """The child processes and the API client of one demo run."""

    def __init__(self, args: argparse.Namespace, workdir: Path) -> None:
        self.args = args
        self.workdir = workdir
        self.base = f"http://127.0.0.1:{args.port}"
        self.router = f"tcp/127.0.0.1:{args.zenoh_port}"
        self.procs: list[tuple[str, subprocess.Popen[bytes]]] = []
        self.stop_requested = threading.Event()
        self.token = ""
        self.mission_id: str | None = None

    # -- processes --------------------------------------------------------------------------
    def spawn(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "skyring.cli", *argv],
            env={**os.environ, **(env or {})},
            start_new_session=True,  # Ctrl-C reaches the demo only; it stops the children in order
            preexec_fn=die_with_parent,  # and a SIGKILLed demo leaves none behind
        )
        self.procs.append((name, proc))
        return proc

    def stop_all(self) -> None:
        for name, proc in reversed(self.procs):  # agents, target, then the ground station
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    sys.stderr.write(f"skyring demo: {name} did not stop in 15 s, killed\n")
                    proc.kill()
                    proc.wait()

    def dead(self) -> str | None:
        for name, proc in self.procs:
            if proc.poll() is not None:
                return f"{name} exited with status {proc.returncode}"
        return None

    # -- bus credentials (docs/operations.md, bus security) -----------------------------------
    def issue_bus(self, ids: list[str], hosts: int) -> dict[str, Path] | None:
        """A random password per process of this run (0600 files in the run's private folder), or
        None with ``--insecure-bus``. Children get the path of their own file, never a secret."""
        if self.args.insecure_bus:
            sys.stderr.write("skyring demo: warning: the Zenoh bus is unauthenticated (--insecure-bus)\n")
            return None
        from protocol.bus_auth import Identity, issue

        identities = [
            Identity("router", "router"),
            Identity("storage", "storage"),
            Identity("target", "target", target_ids=("target-1",)),
            *(
                Identity(f"demo-host-{h + 1}", "agent", uav_ids=tuple(ids[h::hosts]), host_id=f"demo-host-{h + 1}")
                for h in range(hosts)
            ),
        ]
        return issue(self.workdir / "bus", identities)

    @staticmethod
    def station_bus_env(bus: dict[str, Path] | None) -> dict[str, str]:
        if bus is None:
            return {"SKYRING_ZENOH_AUTH": "false"}
        return {
            "SKYRING_ZENOH_AUTH": "true",
            "SKYRING_ZENOH_CREDENTIALS_FILE": str(bus["router"]),
            "SKYRING_ZENOH_STORAGE_CREDENTIALS_FILE": str(bus["storage"]),
        }

    @staticmethod
    def bus_args(bus: dict[str, Path] | None, user: str) -> list[str]:
        return ["--credentials", str(bus[user])] if bus is not None else ["--insecure-bus"]

    # -- API --------------------------------------------------------------------------------
    def request(self, method: str, path: str, body: Any = None, timeout_s: float = 30.0) -> Any:
        import httpx

        r = httpx.request(
            method, self.base + path, json=body, timeout=timeout_s, headers={"Authorization": f"Bearer {self.token}"}
        )
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            raise ApiCallError(f"{method} {path}: {r.status_code} {detail}", r.status_code)
        return r.json() if r.content else None

    def wait_for(self, what: str, check: Any, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not self.stop_requested.is_set():
            problem = self.dead()
            if problem is not None:
                raise RuntimeError(f"{problem} while waiting for {what}")
            try:
                if check():
                    return
            except Exception:  # not up yet
                pass
            time.sleep(0.2)
        if not self.stop_requested.is_set():
            raise RuntimeError(f"timed out after {timeout_s:g} s waiting for {what}")

    # -- the run ----------------------------------------------------------------------------
    def run(self) -> int:
        import httpx

        from protocol.presets import load_preset
        from server.store import make_engine, repo, upgrade, writes

        a = self.args
        spec = load_preset(a.preset)
        spec_path = self.workdir / f"{a.preset}.json"
        spec_path.write_text(spec.model_dump_json(indent=2))
        if a.database_url.startswith("sqlite:///") and not a.database_url.startswith("sqlite:////"):
            Path(a.database_url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        upgrade(a.database_url)
        engine = make_engine(a.database_url)
        with writes(engine).begin() as conn:
            self.token = repo.create_token(
                conn, f"demo operator {time.strftime('%Y-%m-%d %H:%M:%S')}", "operator"
            ).plaintext
        engine.dispose()

        ids = [u.id for u in spec.uavs]
        hosts = max(1, min(a.hosts, len(ids)))
        bus = self.issue_bus(ids, hosts)
        self.spawn(
            "ground station",
            ["serve", "--port", str(a.port), "--log-level", "warning"],
            env={
                "SKYRING_DATABASE_URL": a.database_url,
                "SKYRING_ZENOH_LISTEN": json.dumps([self.router]),
                **self.station_bus_env(bus),
            },
        )
        self.wait_for("the ground station", lambda: httpx.get(self.base + "/readyz", timeout=2).status_code == 200, 60)
        for m in self.request("GET", "/api/v1/missions?state=running")["missions"]:
            ours = {u.id for u in spec.uavs}
            if ours & {u["uav_id"] for u in m["uavs"]}:
                print(f"aborting mission {m['id']} left running by an earlier run (same UAV ids)", flush=True)
                self.request("POST", f"/api/v1/missions/{m['id']}/abort")
        t = spec.target
        self.spawn(
            "target",
            ["target", "--id", "target-1", "--position", f"{t.position_m[0]},{t.position_m[1]}",
             "--velocity", f"{t.velocity_mps[0]},{t.velocity_mps[1]}", "--time-scale", str(a.time_scale),
             "--connect", self.router, *self.bus_args(bus, "target")],
        )  # fmt: skip
        for h in range(hosts):
            mine = ids[h::hosts]
            argv = ["agent", "--from-spec", str(spec_path), "--host-id", f"demo-host-{h + 1}", "--connect", self.router]
            argv += self.bus_args(bus, f"demo-host-{h + 1}")
            for uid in mine:
                argv += ["--id", uid]
            self.spawn(f"agent host {h + 1}", argv)

        def all_active() -> bool:
            fleet = {u["uav_id"]: u for u in self.request("GET", "/api/v1/uavs")["uavs"]}
            return all(fleet.get(u, {}).get("link") == "active" for u in ids)

        self.wait_for(f"{len(ids)} UAVs", all_active, 60)
        if self.stop_requested.is_set():
            return 0
        mission = self.request("POST", "/api/v1/missions", spec.model_dump(mode="json"))
        self.mission_id = mission["id"]
        self.request("POST", f"/api/v1/missions/{self.mission_id}/start", {"time_scale": a.time_scale})
        print(
            f"\nSkyring demo: {a.preset}, {len(ids)} UAVs on {hosts} agent host(s), time scale {a.time_scale:g}\n"
            f"  dashboard:      {self.base}/\n"
            f"  API docs:       {self.base}/docs\n"
            f"  operator token: {self.token}\n"
            f"  mission:        {self.mission_id} (running)\n"
            "Ctrl-C stops everything.\n",
            flush=True,
        )
        self.tail(a.duration)
        return 0

    def tail(self, duration_s: float | None) -> None:
        """Print notable events of the mission, then (once it is deleted) the fleet's link changes,
        until asked to stop (or ``duration_s`` wall seconds)."""
        end = None if duration_s is None else time.monotonic() + duration_s
        seen = 0
        links: dict[str, str] = {}
        last_error: str | None = None
        while not self.stop_requested.is_set() and (end is None or time.monotonic() < end):
            problem = self.dead()
            if problem is not None:
                raise RuntimeError(problem)
            try:
                if self.mission_id is not None:
                    seen += self._print_events(seen)
                else:
                    self._print_links(links)
                last_error = None
            except ApiCallError as e:
                if e.status == 404 and self.mission_id is not None:
                    print(f"mission {self.mission_id} is gone (deleted); tailing the fleet's links", flush=True)
                    self.mission_id = None
                elif str(e) != last_error:
                    sys.stderr.write(f"skyring demo: {e}\n")
                    last_error = str(e)
            except Exception as e:  # the ground station busy or restarting: said once until it answers
                if str(e) != last_error:
                    sys.stderr.write(f"skyring demo: API not reachable: {e}\n")
                    last_error = str(e)
            self.stop_requested.wait(1.0)

    def _print_events(self, seen: int) -> int:
        """Print the mission's notable events from ``offset`` ``seen`` on; how many events were read."""
        events = self.request("GET", f"/api/v1/missions/{self.mission_id}/events?offset={seen}")["events"]
        for ev in events:
            if ev["type"].startswith(NOTABLE):
                print(f"[t={ev['t_s'] or 0.0:8.1f} s] {ev['type']}: {_summary(ev)}", flush=True)
        return len(events)

    def _print_links(self, links: dict[str, str]) -> None:
        """Print each UAV whose link state changed since ``links`` (updated in place)."""
        for u in self.request("GET", "/api/v1/uavs")["uavs"]:
            before = links.get(u["uav_id"])
            if before != u["link"]:
                change = u["link"] if before is None else f"{before} -> {u['link']}"
                print(f"fleet: {u['uav_id']} {change}", flush=True)
                links[u["uav_id"]] = u["link"]

    def finish(self) -> None:
        """Complete the mission (UAVs released) so the store holds no half-run mission, then stop."""
        if self.mission_id is not None and self.dead() is None:
            try:
                self.request("POST", f"/api/v1/missions/{self.mission_id}/complete", timeout_s=20)
                print(f"mission {self.mission_id} completed", flush=True)
            except ApiCallError as e:
                if e.status == 404:
                    print(f"mission {self.mission_id} is gone (deleted)", flush=True)
                else:
                    sys.stderr.write(f"skyring demo: could not complete the mission: {e}\n")
            except Exception as e:
                sys.stderr.write(f"skyring demo: could not complete the mission: {e}\n")
        self.stop_all()


def _summary(ev: dict[str, Any]) -> str:
    d = ev.get("detail") or {}
    if ev["type"] == "mission.converged":
        return f"converged at t={d.get('t_s', 0.0):.1f} s (radius error {d.get('radius_error_max_m', 0.0):.2f} m)"
    keys = ("reason", "uav_id", "kind", "slot_ids", "spacing_deg")
    return ", ".join(f"{k}={d[k]}" for k in keys if k in d) or "-"


def run(args: argparse.Namespace) -> int:
    for name, port in (("--port", args.port), ("--zenoh-port", args.zenoh_port)):
        if not 1 <= port <= 65535:
            return fail("demo", f"{name} must be in 1..65535, got {port}")
    if args.hosts < 1:
        return fail("demo", f"--hosts must be >= 1, got {args.hosts}")
    from protocol.presets import preset_names

    if args.preset not in preset_names():
        return fail("demo", f"unknown preset {args.preset!r}: one of {', '.join(preset_names())}")
    with tempfile.TemporaryDirectory(prefix="skyring-demo-") as tmp:
        demo = Demo(args, Path(tmp))

        on_shutdown(demo.stop_requested.set)  # never Event.set inside a handler (skyring.runtime)
        try:
            rc = demo.run()
        except RuntimeError as e:
            sys.stderr.write(f"skyring demo: error: {e}\n")
            rc = 1
        finally:
            demo.finish()
    print("skyring demo: stopped", flush=True)
    return rc
