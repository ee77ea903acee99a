"""A stand-in ground station for the console's load test only: the built console, the few REST
answers the console reads, and a WebSocket that streams ``n`` UAVs on a 300 m ring at 10 Hz in
the exact shapes of docs/api.md (``server_info``, ``subscribed``, ``state`` with wire
``uav_state`` samples, ``metrics``). The real station cannot fly 1000 agents on this 2-core
machine next to a browser; everything else in tests/browser runs against the real one.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from protocol.zenoh_config import free_loopback_port

MISSION_ID = "m-load"
RADIUS_M = 300.0


def _ids(n: int) -> list[str]:
    return [f"uav-{i:04d}" for i in range(n)]


def _mission(n: int) -> dict[str, Any]:
    ids = _ids(n)
    spec = {
        "name": f"load-{n}",
        "architecture": "ring",
        "standoff_radius_m": RADIUS_M,
        "airspeed_min_mps": 10.0,
        "airspeed_max_mps": 30.0,
        "turn_rate_max_radps": 0.3,
        "target": {"position_m": [0, 0]},
        "uavs": [{"id": u, "position_m": [0, 0]} for u in ids],
    }
    uavs = [
        {
            "uav_id": u,
            "slot": i,
            "neighbour_ids": [ids[i - 1], ids[(i + 1) % n]],
            "spacing_rad": 2 * math.pi / n,
            "spacing_deg": 360 / n,
            "active": True,
            "link": "active",
        }
        for i, u in enumerate(ids)
    ]
    return {
        "id": MISSION_ID,
        "name": spec["name"],
        "state": "running",
        "architecture": "ring",
        "ordering": "ccw",
        "target_id": "target-1",
        "t0_ns": 0,
        "time_scale": 1.0,
        "spec": spec,
        "uavs": uavs,
    }


def _frame(n: int, t_s: float) -> tuple[str, str]:
    samples = []
    radius_err: dict[str, float] = {}
    for i, u in enumerate(_ids(n)):
        theta = 2 * math.pi * i / n + t_s * 20 / RADIUS_M
        r = RADIUS_M + 5 * math.sin(i + t_s)
        x, y = r * math.cos(theta), r * math.sin(theta)
        samples.append(
            {
                "kind": "uav_state",
                "v": 1,
                "uav_id": u,
                "seq": int(t_s * 10),
                "t_s": t_s,
                "stamp_ns": time.time_ns(),
                "x_m": x,
                "y_m": y,
                "z_m": 120.0,
                "heading_rad": theta + math.pi / 2,
                "airspeed_mps": 20.0,
                "turn_rate_radps": 20 / RADIUS_M,
                "vx_mps": 0.0,
                "vy_mps": 0.0,
                "mode": "tracking",
                "mission_id": MISSION_ID,
                "slot": i,
                "degraded": False,
                "estimate_x_mps": 0.0,
                "estimate_y_mps": 0.0,
                "range_m": r,
                "bearing_rad": theta,
            }
        )
        radius_err[u] = r - RADIUS_M
    state = json.dumps({"op": "state", "mission_id": MISSION_ID, "samples": samples})
    metrics = {
        "t_s": t_s,
        "n_uavs": n,
        "n_present": n,
        "radius_error_m": radius_err,
        "spacing_error_deg": {u: 0.1 for u in radius_err},
        "airspeed_mps": {u: 20.0 for u in radius_err},
        "min_separation_m": 2 * math.pi * RADIUS_M / n,
        "converged": False,
        "converged_at_s": None,
        "alerts": [],
    }
    return state, json.dumps({"op": "metrics", "mission_id": MISSION_ID, "metrics": metrics})


def app(web_dist: Path, n: int) -> Starlette:
    mission = _mission(n)
    ids = _ids(n)
    graph = {
        "mission_id": MISSION_ID,
        "architecture": "ring",
        "ordering": "ccw",
        "slot_ids": ids,
        "kind": "ring",
        "ids": ids,
        "adjacency": [],
        "in_degree": [2] * n,
        "laplacian": [],
        "eigenvalues": [[0.0, 0.0]],
        "has_spanning_tree": True,
        "edges": [[ids[i], ids[j % n]] for i in range(n) for j in (i - 1, i + 1)],
    }

    async def api(request: Request) -> Response:
        path = request.url.path
        if path == "/api/v1/missions":
            return JSONResponse({"missions": [mission], "count": 1})
        if path == f"/api/v1/missions/{MISSION_ID}":
            return JSONResponse(mission)
        if path.endswith("/graph"):
            return JSONResponse(graph)
        if path.endswith("/events"):
            return JSONResponse({"mission_id": MISSION_ID, "events": [], "count": 0})
        if path == "/api/v1/whoami":
            return JSONResponse({"name": "fake admin", "role": "admin", "token_id": "fake"})
        if path == "/api/v1/uavs":
            return JSONResponse({"uavs": [], "count": 0})
        if path == "/api/v1/presets":
            return JSONResponse({"presets": []})
        if path == "/api/v1/feasibility":
            return JSONResponse({"feasible": True, "errors": [], "warnings": [], "spacing_deg": 90, "slot_order": []})
        return JSONResponse({"detail": "not in the fake", "code": "not_found"}, status_code=404)

    async def ws(socket: WebSocket) -> None:
        offered = [p.strip() for p in socket.headers.get("sec-websocket-protocol", "").split(",")]
        await socket.accept(subprotocol="skyring.v1" if "skyring.v1" in offered else None)
        info = {"op": "server_info", "version": "fake", "capabilities": {}, "session_id": "fake-session",
                "server_time_ns": time.time_ns()}  # fmt: skip
        await socket.send_text(json.dumps(info))
        msg = json.loads(await socket.receive_text())
        while msg.get("op") != "subscribe":  # subscribe_station comes first
            msg = json.loads(await socket.receive_text())
        await socket.send_text(
            json.dumps({"op": "subscribed", "mission_id": msg["mission_id"], "channels": ["state"], "max_rate_hz": 10})
        )
        await socket.send_text(json.dumps({"op": "dropped", "count": 3}))  # as a slow client would be told
        t0 = time.monotonic()
        try:
            while True:
                t_s = round(time.monotonic() - t0, 1)
                state, metrics = await asyncio.to_thread(_frame, n, t_s)
                await socket.send_text(state)
                await socket.send_text(metrics)
                await asyncio.sleep(max(0.0, t0 + t_s + 0.1 - time.monotonic()))
        except (WebSocketDisconnect, RuntimeError):
            return

    return Starlette(
        routes=[
            Route("/", lambda _r: FileResponse(web_dist / "index.html")),
            Route("/readyz", lambda _r: JSONResponse({"ready": True, "checks": {}})),
            Route("/api/v1/{rest:path}", api, methods=["GET", "POST"]),
            WebSocketRoute("/api/v1/ws", ws),
            Mount("/assets", StaticFiles(directory=web_dist / "assets")),
        ]
    )


@contextmanager
def serve(web_dist: Path, n: int) -> Iterator[str]:
    """Run the fake station on a free loopback port; yields its base URL."""
    port = free_loopback_port()
    server = uvicorn.Server(
        uvicorn.Config(app(web_dist, n), host="127.0.0.1", port=port, log_level="warning", ws="auto")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
