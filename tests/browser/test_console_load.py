"""1000 UAVs at 10 Hz (issue 14): the console keeps up — the CPU its Chromium processes use, the
render loop's frames per second, the virtualised table's DOM size, the charts' envelope —
against a stand-in station (fake_station.py) that streams the real message shapes.

This machine is shared (load averages above 10 on 2 cores are common), which starves the page:
frames per second then say more about the neighbours than about the console, so the test only
asserts that the page does not freeze and that Chromium's processes (CPU seconds per second, read
from /proc for the processes this test's browser started) leave one of the two cores free. Most
of that CPU is Chromium's software raster of the two full-size canvases (--disable-gpu), not the
console's JavaScript. The numbers are printed for the record.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from playwright.sync_api import expect, sync_playwright

from tests.browser.conftest import CHROMIUM, LAUNCH_ARGS, SHOTS, WEB_DIST
from tests.browser.fake_station import serve

pytestmark = pytest.mark.timeout(180)

N = 1000
FPS = """() => new Promise((done) => {
    let n = 0; const t0 = performance.now(); let worst = 0; let last = t0;
    function f(now) { n++; worst = Math.max(worst, now - last); last = now;
        if (now - t0 < 5000) requestAnimationFrame(f); else done([n / ((now - t0) / 1000), worst]); }
    requestAnimationFrame(f);
})"""
_TICK = os.sysconf("SC_CLK_TCK")


def chromium_cpu_s(exclude: set[int] = frozenset()) -> dict[int, float]:  # type: ignore[assignment]
    """CPU seconds (user + system) of every Chromium process, by pid, but ``exclude``."""
    out: dict[int, float] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) in exclude:
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        name = stat.split("(", 1)[1].rsplit(")", 1)[0]
        if name.startswith("chrom"):
            fields = stat.rsplit(")", 1)[1].split()
            out[int(entry.name)] = (int(fields[11]) + int(fields[12])) / _TICK
    return out


def test_a_thousand_uavs_at_10_hz_keep_the_console_responsive() -> None:
    others = set(chromium_cpu_s())
    with serve(WEB_DIST.parent, N) as base, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS)
        page = browser.new_context(viewport={"width": 1920, "height": 1080}).new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(f"{m.text} {m.location}") if m.type == "error" else None)
        try:
            page.goto(base + "/")
            page.get_by_label("Access token").fill("fake-admin-token")
            page.get_by_role("button", name="Sign in").click()
            expect(page.locator("#role")).to_have_text("signed in as admin", timeout=10_000)
            expect(page.locator(".chips")).to_contain_text(f"{N} active", timeout=20_000)
            expect(page.locator("#dropped")).to_have_text("frames dropped: 3")  # the server's notice, shown
            page.wait_for_timeout(2000)
            cpu0, t0 = chromium_cpu_s(others), time.monotonic()
            fps, worst_ms = page.evaluate(FPS)
            cpu1, wall = chromium_cpu_s(others), time.monotonic() - t0
            cores = sum(v - cpu0.get(pid, 0.0) for pid, v in cpu1.items()) / wall
            rows = page.locator(".trows .trow:not([hidden])").count()
            expect(page.locator("#chart-key")).to_contain_text("median")
            points = int(page.locator("#chart-radius").get_attribute("data-points") or 0)
            SHOTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(SHOTS / "09-load-1000-uavs.png"))
            load = os.getloadavg()[0]
            print(f"\n{N} UAVs at 10 Hz: Chromium used {cores:.2f} cores; {fps:.1f} frames/s, worst frame "
                  f"{worst_ms:.0f} ms (load average {load:.1f}); {rows} table rows in the DOM")  # fmt: skip
            assert cores < 1.5, f"{cores:.2f} cores: the console would take the whole machine"
            assert fps >= 0.5 and worst_ms < 5000, f"{fps:.1f} frames/s, worst {worst_ms:.0f} ms: the page froze"
            assert rows < 80, rows
            assert points >= 10, points
            assert errors == [], errors
        finally:
            browser.close()
