"""The operator console against a real ground station, in Chromium (tests/browser/conftest.py).

In file order: a bad token is refused with its reason; a viewer sees the draft mission but the
start control is disabled with the reason, and the API refuses it when forced; an infeasible
field shows its condition; an operator starts the ring, the 4 UAVs appear on the circle and
move (the map's pixels change), the charts get points, one UAV is held, a release's what-if is
previewed in its confirmation and cancelled, a killed host's UAVs lose their slots in the table
once re-planned away, and the mission is aborted (at 1920x1080, with 1280x720 shots).
"""

from __future__ import annotations

import hashlib
import math
import re
import time

import pytest
from playwright.sync_api import expect

from tests.browser.conftest import UAVS, Station, Watched, api
from tests.integration.system.conftest import wait_until

pytestmark = pytest.mark.timeout(240)


def test_a_bad_token_shows_the_reason(watched: Watched) -> None:
    page = watched.page
    watched.expected.append(("/api/v1/missions", 401))
    expect(page.get_by_role("button", name="Sign in")).to_be_visible()
    watched.expected.append(("/api/v1/whoami", 401))
    watched.sign_in("skr_nope_not-a-real-token")
    expect(page.locator("#signin-msg")).to_contain_text("Sign-in refused: invalid token", timeout=10_000)
    expect(page.locator("#role")).to_have_text("not signed in")
    assert page.evaluate("sessionStorage.length") == 0, "a refused token must not be kept"
    watched.shot("01-bad-token")


@pytest.mark.parametrize("watched", [(1280, 720)], indirect=True, ids=["1280x720"])
def test_a_viewer_cannot_start_a_mission(watched: Watched, station: Station) -> None:
    page = watched.page
    watched.expected.append((f"/api/v1/missions/{station.mission_id}/start", 403))
    watched.sign_in(station.tokens["viewer"])
    expect(page.locator("#role")).to_have_text("signed in as viewer", timeout=10_000)
    assert station.tokens["viewer"] not in page.url, "the token must never be in the page URL"
    page.get_by_role("tab", name="Missions").click()
    start = page.get_by_role("button", name="Start mission")
    expect(start).to_be_disabled()
    expect(start).to_have_attribute("title", "needs the operator role; you are signed in as viewer")
    expect(page.locator(".missions-panel h3").first).to_contain_text(station.mission_id)
    forced = page.evaluate(
        """async ([id]) => {
            const tok = sessionStorage.getItem("skyring.console.token");
            const headers = {Authorization: `Bearer ${tok}`};
            const r = await fetch(`/api/v1/missions/${id}/start`, {method: "POST", headers});
            return [r.status, await r.json()];
        }""",
        [station.mission_id],
    )
    assert forced[0] == 403 and forced[1]["code"] == "forbidden", forced
    assert "role viewer may not" in forced[1]["detail"]
    watched.shot("02-viewer-start-disabled")


def test_an_infeasible_field_shows_its_reason(watched: Watched, station: Station) -> None:
    page = watched.page
    watched.sign_in(station.tokens["operator"])
    expect(page.locator("#role")).to_have_text("signed in as operator", timeout=10_000)
    page.get_by_role("tab", name="Missions").click()
    expect(page.locator(".feas")).to_contain_text("feasible: spacing 90.0°", timeout=10_000)
    page.get_by_label("Turn rate max (rad/s)").fill("0.05")
    note = page.locator("#n-f-turn_rate_max_radps")
    expect(note).to_contain_text("infeasible", timeout=10_000)
    expect(note).to_contain_text("turn_rate_max_radps")
    expect(page.locator(".feas")).to_contain_text("not feasible")
    expect(page.get_by_role("button", name="Create mission")).to_be_disabled()
    page.get_by_label("Standoff radius r_d (m)").fill("-3")
    expect(page.locator("#n-f-standoff_radius_m")).to_contain_text("greater than 0", timeout=10_000)
    watched.shot("03-infeasible-field")

    # Made feasible again, the form creates a draft, which opens; then it is deleted.
    page.get_by_label("Standoff radius r_d (m)").fill("300")
    page.get_by_label("Turn rate max (rad/s)").fill("0.3")
    page.get_by_label("Name", exact=True).fill("browser-made")
    create = page.get_by_role("button", name="Create mission")
    expect(create).to_be_enabled(timeout=10_000)
    create.click()
    title = page.locator(".missions-panel h3").first
    expect(title).to_contain_text("browser-made", timeout=10_000)
    expect(title).to_contain_text("draft")
    made = title.inner_text().split(" — ")[1]
    page.get_by_role("button", name="Delete mission").click()
    expect(page.locator("dialog#confirm")).to_contain_text(made)
    page.locator("dialog#confirm").get_by_role("button", name="Confirm").click()
    expect(page.locator(".missions-panel .results")).to_contain_text(f"deleted {made}", timeout=10_000)
    assert api(station, "GET", f"/api/v1/missions/{made}", "viewer").status_code == 404


def test_a_preset_fills_the_form_and_the_fleet_view_lists_free_uavs(watched: Watched, station: Station) -> None:
    page = watched.page
    watched.sign_in(station.tokens["viewer"])
    expect(page.locator("#role")).to_have_text("signed in as viewer", timeout=10_000)
    page.get_by_role("tab", name="Missions").click()
    preset = page.get_by_label("Preset")
    expect(preset.locator("option", has_text="paper-2uav-moving")).to_have_count(1, timeout=10_000)
    preset.select_option("paper-2uav-moving")
    expect(page.get_by_label("Architecture")).to_have_value("chain")
    expect(page.get_by_label("Ordering")).to_have_value("as_listed")
    expect(page.get_by_label("Target velocity vx vy (m/s (ENU))")).to_have_value("5 0")
    expect(page.get_by_label("Adaptive estimator")).to_be_checked()
    assert page.locator("#f-uavs").input_value().splitlines()[0] == "uav-1 -600 400 0 100"
    expect(page.locator(".feas")).to_contain_text("feasible: spacing", timeout=10_000)
    # The draft's UAVs fly no mission: the station's fleet view lists them, each with its link.
    for u in UAVS:
        expect(page.locator(f'.free-uavs li[data-id="{u}"]')).to_contain_text("active", timeout=10_000)
    watched.shot("03b-preset-and-free-uavs")
    # The console logged in without a token in any URL: subprotocol (conftest checks the socket URLs).
    assert watched.sockets and all(u.endswith("/api/v1/ws") for u in watched.sockets), watched.sockets


def _map_digest(watched: Watched) -> str:
    return hashlib.sha256(watched.page.locator("#map").screenshot()).hexdigest()


_CHARTS_FIT = """[...document.querySelectorAll('.chart .uplot')].every(
    (u) => u.getBoundingClientRect().width <= u.parentElement.clientWidth + 1)"""


def _resize(watched: Watched, width: int, height: int) -> None:
    """A new viewport, once the charts have been re-laid out for it (they rebuild twice a second);
    the page must fit its width (no horizontal scrollbar on the document)."""
    watched.page.set_viewport_size({"width": width, "height": height})
    assert wait_until(lambda: bool(watched.page.evaluate(_CHARTS_FIT)), 10), f"charts not re-laid out at {width} px"
    assert watched.page.evaluate("document.documentElement.scrollWidth <= window.innerWidth"), width


@pytest.mark.parametrize("watched", [(1920, 1080)], indirect=True)
def test_an_operator_starts_watches_holds_one_uav_and_aborts(watched: Watched, station: Station) -> None:
    """The operator's flow at 1920x1080, with 1280x720 shots of the running fleet and of a re-plan."""
    page = watched.page
    page.goto(f"{station.base}/#/mission/{station.mission_id}/missions")
    watched.sign_in(station.tokens["operator"])
    expect(page.locator("#role")).to_have_text("signed in as operator", timeout=10_000)
    page.get_by_role("tab", name="Missions").click()
    page.get_by_label("Time scale (mission s per wall s)").fill("5")
    page.get_by_role("button", name="Start mission").click()
    expect(page.locator(".missions-panel .results")).to_contain_text("started", timeout=30_000)
    expect(page.locator("#feed")).to_have_text("feed: live", timeout=15_000)

    page.get_by_role("tab", name="Fleet").click()
    for u in UAVS:
        row = page.locator(f'.trow[data-id="{u}"]')
        expect(row).to_be_visible(timeout=15_000)
        expect(row.locator(".c-link")).to_contain_text("active", timeout=10_000)
    expect(page.locator(".chips")).to_contain_text("4 active")
    watched.shot("04-running-fleet")
    _resize(watched, 1280, 720)
    expect(page.locator('.trow[data-id="uav-4"]')).to_be_visible()
    watched.shot("04b-running-fleet-1280x720")
    _resize(watched, 1920, 1080)
    before = _map_digest(watched)
    time.sleep(1.5)
    after = _map_digest(watched)
    assert before != after, "the map did not change in 1.5 s of a running mission"
    for chart in ("radius", "spacing", "airspeed", "turn", "separation"):
        assert wait_until(
            lambda c=chart: int(page.locator(f"#chart-{c}").get_attribute("data-points") or 0) >= 5, 15
        ), chart
    # On the circle: each UAV's r - r_d in the table is the API's live metric for it.
    metrics = api(station, "GET", f"/api/v1/missions/{station.mission_id}/metrics", "viewer").json()
    for u in UAVS:
        shown = page.locator(f'.trow[data-id="{u}"] .c-radius_error_m').inner_text()
        assert shown != "–", f"no radius error for {u}"
        assert abs(float(shown) - metrics["radius_error_m"][u]) < 60, (u, shown, metrics["radius_error_m"][u])
    # The target's measured state (the target process publishes it): in the live metrics, and on the map.
    measured = metrics.get("target")
    assert measured is not None and measured["target_id"] == "target-1", metrics.get("target")
    assert wait_until(lambda: page.locator("#map").get_attribute("data-measured-target") is not None, 10)
    mx, my = (float(v) for v in (page.locator("#map").get_attribute("data-measured-target") or "").split())
    assert abs(mx - measured["x_m"]) < 60 and abs(my - measured["y_m"]) < 60, (mx, my, measured)
    watched.shot("05-running-map-charts")

    page.get_by_role("checkbox", name="select uav-2").check()
    page.get_by_role("button", name="Hold selected").click()
    dialog = page.locator("dialog#confirm")
    expect(dialog).to_contain_text("uav-2")
    watched.shot("06-hold-confirm")
    dialog.get_by_role("button", name="Confirm").click()
    expect(page.locator(".fleet .results")).to_contain_text("uav-2: hold ok", timeout=15_000)
    expect(page.locator('.trow[data-id="uav-2"] .c-mode')).to_have_text("hold", timeout=10_000)
    watched.shot("07-held")

    # What-if before a release: the survivors' formation as the server's re-plan would make it; cancelled.
    version = api(station, "GET", f"/api/v1/missions/{station.mission_id}", "viewer").json()["version"]
    want = api(station, "POST", f"/api/v1/missions/{station.mission_id}/release-preview", "viewer",
               {"uav_ids": ["uav-2"]}).json()  # fmt: skip
    assert want["outcome"] == "replanned" and len(want["slot_ids"]) == 3, want
    page.get_by_role("button", name="Release selected").click()
    preview = dialog.locator("section.preview")
    expect(preview).to_contain_text(f"slot order {' → '.join(want['slot_ids'])}", timeout=10_000)
    expect(preview).to_contain_text("θ_d 90.0° → 120.0°")
    expect(preview).to_contain_text("spanning tree: yes")
    expect(preview).to_contain_text("predicted spacing convergence ≈")
    expect(preview.locator("tbody tr")).to_have_count(3)
    watched.shot("07a-release-preview")
    dialog.get_by_role("button", name="Cancel").click()
    expect(dialog).not_to_be_visible()
    after = api(station, "GET", f"/api/v1/missions/{station.mission_id}", "viewer").json()
    assert after["version"] == version and "uav-2" in [u["uav_id"] for u in after["uavs"]]

    page.get_by_role("tab", name="Graph").click()
    expect(page.locator(".graph-panel")).to_contain_text("has a spanning tree: yes")
    expect(page.locator(".graph-panel table.matrix").first).to_contain_text("uav-1")
    expect(page.locator("canvas.polar")).to_have_attribute("data-gaps", "4", timeout=5_000)  # the ring's 4 gaps
    watched.shot("07b-graph")
    # A killed agent host: its UAVs are never shown as fresh — the word, not only the colour.
    station.system.kill("host-b")
    page.get_by_role("tab", name="Fleet").click()
    for u in UAVS[2:]:
        expect(page.locator(f'.trow[data-id="{u}"] .c-link')).to_contain_text("lost", timeout=10_000)
    expect(page.locator(".chips")).to_contain_text("2 lost")
    # once re-planned without them, the lost UAVs have no slot and their rows say so
    for u in UAVS[2:]:
        expect(page.locator(f'.trow[data-id="{u}"] .c-slot')).to_have_text("—", timeout=15_000)
        expect(page.locator(f'.trow[data-id="{u}"]')).to_have_class(re.compile(r"\bremoved\b"))
    slots = sorted(page.locator(f'.trow[data-id="{u}"] .c-slot').inner_text() for u in UAVS[:2])
    assert slots == ["0", "1"], slots
    watched.shot("07d-host-killed")
    _resize(watched, 1280, 720)
    # following the target keeps the formation on the smaller map (it zooms out if it must) ...
    expect(page.locator("#follow")).to_be_checked()
    expect(page.locator("#map")).to_have_attribute("data-uavs-off-map", "0", timeout=5_000)
    watched.shot("07e-host-killed-1280x720")
    # ... and zooming in past the formation stops following rather than being undone
    for _ in range(8):
        page.get_by_role("button", name="Zoom in").click()
    expect(page.locator("#follow")).not_to_be_checked()
    page.locator("#follow").check()
    expect(page.locator("#map")).to_have_attribute("data-uavs-off-map", "0", timeout=5_000)
    _resize(watched, 1920, 1080)

    # The events name UAVs (since no constraint alert is raised before t0 any more, the first
    # events that name one are the killed host's uav.lost): a click centres the map on it.
    page.get_by_role("tab", name="Events").click()
    history = page.locator(".events li")
    expect(history.filter(has_text="mission.started").first).to_be_visible(timeout=10_000)
    expect(page.locator(".events li button").first).to_be_visible(timeout=15_000)
    page.locator(".events li button", has_text="uav-3").first.click()
    expect(page.locator("#follow")).not_to_be_checked()  # centred on the UAV, no longer following
    watched.shot("07c-events")

    page.get_by_role("tab", name="Missions").click()
    page.get_by_role("button", name="Abort mission").click()
    expect(dialog).to_contain_text(station.mission_id)
    dialog.get_by_role("button", name="Confirm").click()
    expect(page.locator(".missions-panel .results")).to_contain_text("aborted", timeout=30_000)
    r = api(station, "GET", f"/api/v1/missions/{station.mission_id}", "viewer")
    assert r.json()["state"] == "aborted"
    watched.shot("08-aborted")


def test_replay_seeks_to_an_event_and_the_uavs_jump_to_their_stored_positions(
    watched: Watched, station: Station
) -> None:
    """The mission flown (and aborted) above, replayed from its stored telemetry."""
    page = watched.page
    mid = station.mission_id
    page.goto(f"{station.base}/#/mission/{mid}/fleet")
    watched.sign_in(station.tokens["viewer"])
    expect(page.locator("#mission-title")).to_contain_text("aborted", timeout=10_000)
    page.get_by_role("button", name="Replay").click()
    bar = page.get_by_role("toolbar", name="Replay")
    expect(bar.locator(".replay-badge")).to_have_text("REPLAY")
    expect(bar).to_contain_text("frames every", timeout=20_000)
    step = float(re.search(r"frames every ([0-9.]+) s", bar.inner_text())[1])  # type: ignore[index]
    assert 0.1 <= step <= 1.0, step  # about the UAVs' own sample interval (time scale 5)
    jump = page.get_by_label("Jump to event")
    lost = jump.locator("option", has_text="uav.lost").first
    t_event = float(lost.get_attribute("value") or "nan")
    jump.select_option(value=lost.get_attribute("value"))
    expect(bar.locator(".replay-clock")).to_contain_text("t = ", timeout=5_000)
    shown_t = float(bar.locator(".replay-clock").inner_text().split()[2])
    assert abs(shown_t - t_event) <= step + 1e-9, (shown_t, t_event)
    # The table shows each UAV's newest stored sample at that instant: r - r_d from the frames API's range_m.
    span = api(station, "GET", f"/api/v1/missions/{mid}/telemetry/span", "viewer").json()
    frames = api(station, "GET", f"/api/v1/missions/{mid}/telemetry/frames?since_s={span['first_t_s']}"
                 f"&until_s={t_event}&step_s={step}", "viewer").json()  # fmt: skip
    assert frames["t_s"][-1] <= t_event < frames["t_s"][-1] + step + 1e-9, (frames["t_s"][-1], t_event)
    cols = frames["columns"]
    for u in UAVS[:2]:  # on host-a: flying throughout (uav-2 held: its samples have no range)
        j = frames["uav_ids"].index(u)
        k = max(i for i, x in enumerate(cols["x_m"][j]) if x is not None)  # its newest sample
        r = cols["range_m"][j][k]
        r = math.hypot(cols["x_m"][j][k], cols["y_m"][j][k]) if r is None else r  # target at (0, 0)
        cell = page.locator(f'.trow[data-id="{u}"] .c-radius_error_m')
        expect(cell).to_have_text(f"{r - 300.0:.2f}", timeout=5_000)
    expect(page.locator(".events li").filter(has_text="uav.lost").first).to_be_attached()
    watched.shot("12-replay-at-event")
    before = _map_digest(watched)

    # Seek to the first frame: the UAVs jump back to their start; then play at 50x.
    page.get_by_label("Replay time").fill("0")
    expect(bar.locator(".replay-clock")).to_contain_text(f"t = {span['first_t_s']:.1f} s", timeout=5_000)
    assert _map_digest(watched) != before, "the map did not change after a seek"
    watched.shot("13-replay-start")
    page.get_by_label("Replay speed").select_option("50")
    bar.get_by_role("button", name="Play", exact=True).click()
    assert wait_until(lambda: float(bar.locator(".replay-clock").inner_text().split()[2]) > span["first_t_s"] + 10, 15)
    bar.get_by_role("button", name="Pause").click()
    page.get_by_role("tab", name="Graph").click()
    expect(page.locator(".graph-panel")).to_contain_text("has a spanning tree: yes")  # the plan is kept
    bar.get_by_role("button", name="Exit replay").click()
    expect(bar).to_be_hidden()


def test_the_feed_says_it_reconnects_and_comes_back_after_a_server_restart(watched: Watched, station: Station) -> None:
    page = watched.page
    # While the server is down, Chromium logs each refused request and WebSocket; nothing else may appear.
    watched.tolerated += [
        re.compile(
            r"net::ERR_(CONNECTION_REFUSED|CONNECTION_RESET|CONNECTION_CLOSED|SOCKET_NOT_CONNECTED|EMPTY_RESPONSE)"
        ),
        re.compile(r"WebSocket connection to 'ws://127\.0\.0\.1"),
    ]
    watched.sign_in(station.tokens["viewer"])
    expect(page.locator("#feed")).to_have_text("feed: live", timeout=15_000)
    session = page.locator("#session")
    expect(session).to_contain_text("server session ", timeout=10_000)
    expect(session).not_to_contain_text("restarted")
    station.system.stop("server")
    expect(page.locator("#feed")).to_contain_text("reconnecting (attempt", timeout=15_000)
    expect(page.locator("#ready")).to_contain_text("server not ready", timeout=15_000)
    watched.shot("10-server-down")
    station.system.serve()
    expect(page.locator("#feed")).to_have_text("feed: live", timeout=40_000)
    expect(page.locator("#ready")).to_have_text("server ready", timeout=15_000)
    # A new session id: the console tells a restarted server from a reconnect.
    expect(session).to_contain_text("(restarted 1×)", timeout=10_000)
    watched.shot("11-server-back")
