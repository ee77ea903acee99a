"""The operator console in a real browser: Debian's Chromium driven by Python Playwright (its
driver comes in the wheel; no browser download) against a real ``skyring serve`` (temporary
SQLite file, free ports, embedded Zenoh router) with real agent hosts and a target process.

One system per module (the start-up is most of the cost); each test gets its own browser
context, whose every request is intercepted: anything not addressed to 127.0.0.1 is aborted
and counted, and console errors are collected — both must stay empty. Each step saves a
screenshot under ``out/web-test/``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import (
    Browser,
    BrowserContext,
    ConsoleMessage,
    Page,
    Playwright,
    Request,
    Route,
    sync_playwright,
)

from protocol.presets import load_preset
from tests.integration.system.conftest import System, wait_until

CHROMIUM = Path("/usr/bin/chromium")
SHOTS = Path(__file__).resolve().parents[2] / "out" / "web-test"
WEB_DIST = Path(__file__).resolve().parents[2] / "web" / "dist" / "index.html"
UAVS = ["uav-1", "uav-2", "uav-3", "uav-4"]
LAUNCH_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
               "--disable-sync"]  # fmt: skip

if not CHROMIUM.exists() or not WEB_DIST.exists():
    why = f"no {CHROMIUM} (apt-get install -y chromium)" if not CHROMIUM.exists() else "no web/dist (make web)"
    if os.environ.get("SKYRING_REQUIRE_BROWSER") == "1":
        raise RuntimeError(f"browser tests required but {why}")
    pytest.skip(why, allow_module_level=True)


@dataclass
class Station:
    """The running system, its tokens by role, and the mission the tests fly."""

    system: System
    tokens: dict[str, str]
    mission_id: str

    @property
    def base(self) -> str:
        return self.system.base


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    work = tmp_path_factory.mktemp("browser")
    spec = load_preset("paper-4uav-ring")
    spec_path = work / "paper-4uav-ring.json"
    spec_path.write_text(spec.model_dump_json())
    s = System(work)
    try:
        s.serve()
        s.target()
        s.agents(spec_path, {"host-a": UAVS[:2], "host-b": UAVS[2:]})

        def all_active() -> bool:
            fleet = {u["uav_id"]: u["link"] for u in s.api("GET", "/api/v1/uavs")["uavs"]}
            return all(fleet.get(u) == "active" for u in UAVS)

        assert wait_until(all_active, 60), s.all_logs()
        tokens = {r: s.api("POST", "/api/v1/tokens", {"name": f"browser {r}", "role": r})["token"] for r in
                  ("viewer", "operator")}  # fmt: skip
        mission_id = s.api("POST", "/api/v1/missions", json.loads(spec_path.read_text()))["id"]
        yield Station(s, tokens, mission_id)
    finally:
        for name in reversed(list(s.procs)):
            s.stop(name)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as pw:
        b = _launch(pw)
        try:
            yield b
        finally:
            b.close()


def _launch(pw: Playwright) -> Browser:
    return pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS)


@dataclass
class Watched:
    """A page whose requests and console are watched."""

    page: Page
    context: BrowserContext
    outside: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    sockets: list[str] = field(default_factory=list)
    expected: list[tuple[str, int]] = field(default_factory=list)
    """(path, status) of refusals the page causes on purpose; Chromium logs each failed load as a
    console error."""
    tolerated: list[re.Pattern[str]] = field(default_factory=list)
    """Console errors a test causes on purpose (e.g. a refused connection while the server is down)."""

    def shot(self, name: str) -> Path:
        SHOTS.mkdir(parents=True, exist_ok=True)
        path = SHOTS / f"{name}.png"
        self.page.screenshot(path=str(path))
        return path

    def sign_in(self, token: str) -> None:
        self.page.get_by_label("Access token").fill(token)
        self.page.get_by_role("button", name="Sign in").click()


_LOOPBACK = re.compile(r"^(https?|wss?)://127\.0\.0\.1(:\d+)?/")


@pytest.fixture
def watched(browser: Browser, station: Station, request: pytest.FixtureRequest) -> Iterator[Watched]:
    size = getattr(request, "param", (1600, 900))
    context = browser.new_context(viewport={"width": size[0], "height": size[1]})
    w = Watched(context.new_page(), context)

    def route(r: Route, req: Request) -> None:
        w.requests.append(req.url)
        if _LOOPBACK.match(req.url) or req.url.startswith(("data:", "blob:")):
            r.continue_()
        else:
            w.outside.append(req.url)
            r.abort()

    def console(msg: ConsoleMessage) -> None:
        if msg.type != "error":
            return
        failed = re.match(r"Failed to load resource: the server responded with a status of (\d+)", msg.text)
        url = str(msg.location.get("url", ""))
        if failed and any(url.split("?")[0].endswith(p) and int(failed[1]) == st for p, st in w.expected):
            return
        if any(t.search(msg.text) for t in w.tolerated):
            return
        w.errors.append(f"{msg.text} ({url})")

    context.route("**/*", route)
    w.page.on("console", console)
    w.page.on("pageerror", lambda e: w.errors.append(f"page error: {e}"))
    w.page.on("websocket", lambda ws: w.sockets.append(ws.url))
    w.page.goto(station.base + "/")
    try:
        yield w
        assert w.outside == [], f"requests left 127.0.0.1: {w.outside}"
        assert all(_LOOPBACK.match(u) for u in w.sockets), w.sockets
        assert not any("token=" in u for u in w.sockets), f"a token in a WebSocket URL: {w.sockets}"
        assert w.errors == [], w.errors
        assert w.requests, "no request was seen: the interception is not working"
    finally:
        context.close()


def api(station: Station, method: str, path: str, role: str, body: Any = None) -> httpx.Response:
    """A call of the API as ``role`` (the browser's token of that role)."""
    headers = {"Authorization": f"Bearer {station.tokens[role]}"}
    return httpx.request(method, station.base + path, json=body, headers=headers, timeout=30)
