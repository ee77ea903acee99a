import { describe, expect, it } from "vitest";
import { stateColumns } from "../src/feed/frames";
import { Store, TRAIL } from "../src/store";

function sample(id: string, t: number, x: number, y: number, extra: Record<string, unknown> = {}) {
  return { kind: "uav_state", v: 1, uav_id: id, seq: 1, t_s: t, stamp_ns: 0, x_m: x, y_m: y, z_m: 120, heading_rad: 0,
    airspeed_mps: 20, turn_rate_radps: 0.05, vx_mps: 0, vy_mps: 0, mode: "tracking", mission_id: "m-1", slot: 0,
    degraded: false, range_m: Math.hypot(x - 100, y - 50), bearing_rad: Math.atan2(y - 50, x - 100), ...extra };
}

describe("Store", () => {
  it("keeps the newest state per UAV, a bounded trail and places the target from range and bearing", () => {
    let now = 0;
    const st = new Store(() => now);
    for (let k = 0; k < 30; k++) {
      now = k * 100;
      st.applyState(stateColumns([sample("uav-1", k * 0.1, 400 + k, 50), sample("uav-2", k * 0.1, 100, 350 - k)]));
    }
    expect(st.ids).toEqual(["uav-1", "uav-2"]);
    expect(st.x[0]).toBe(429);
    expect(st.trailLen[0]).toBe(TRAIL);
    expect(st.trailPoint(0, 0)).toEqual([429, 50]);
    expect(st.trailPoint(0, TRAIL - 1)).toEqual([429 - (TRAIL - 1), 50]);
    expect(st.trailPoint(0, TRAIL)).toBeNull();
    expect(st.target!.x).toBeCloseTo(100, 6);
    expect(st.target!.y).toBeCloseTo(50, 6);
    expect(st.turnSeries.length).toBe(30);
  });

  it("ignores a sample older than the one it holds", () => {
    const st = new Store(() => 0);
    st.applyState(stateColumns([sample("uav-1", 5, 1, 1)]));
    st.applyState(stateColumns([sample("uav-1", 4, 9, 9)]));
    expect(st.x[0]).toBe(1);
  });

  it("ages links on its own clock: stale after 1 s, lost after 3 s; the server can only make it worse", () => {
    let now = 0;
    const st = new Store(() => now);
    st.applyState(stateColumns([sample("uav-1", 0, 1, 1)]));
    expect(st.link(0, 999)).toBe("active");
    expect(st.link(0, 1001)).toBe("stale");
    expect(st.link(0, 3001)).toBe("lost");
    st.applyEvent({ type: "uav.lost", mission_id: "m-1", detail: { uav_id: "uav-1" }, t_s: 0, stamp_ns: 0 });
    expect(st.link(0, 10)).toBe("lost"); // fresh by age, lost by the server's word
    now = 50;
    st.applyState(stateColumns([sample("uav-1", 0.1, 1, 1)]));
    expect(st.link(0, 60)).toBe("active"); // heard again
    expect(st.linkCounts(2000)).toEqual({ active: 0, stale: 1, lost: 0 });
  });

  it("pins alerts until cleared and takes the metrics' list as the truth", () => {
    const st = new Store(() => 0);
    const raised = { kind: "separation", uav_ids: ["uav-1", "uav-2"], detail: "12 m", raised_at_s: 3, t_s: 3 };
    st.applyEvent({ type: "alert.raised", mission_id: "m-1", detail: raised, t_s: 3, stamp_ns: 0 });
    expect([...st.alerts.keys()]).toEqual(["separation:uav-1,uav-2"]);
    expect(st.alertedUavs().get("uav-2")).toEqual(["separation"]);
    st.applyEvent({ type: "alert.cleared", mission_id: "m-1", detail: { ...raised, detail: "gone" }, t_s: 4, stamp_ns: 0 });
    expect(st.alerts.size).toBe(0);
    st.applyMetrics({ t_s: 5, radius_error_m: { "uav-1": 2.5, "uav-3": null }, spacing_error_deg: {}, airspeed_mps: {},
      min_separation_m: 80, alerts: [{ kind: "link", uav_ids: ["uav-3"], detail: "stale", raised_at_s: 4.5 }] });
    expect([...st.alerts.keys()]).toEqual(["link:uav-3"]);
    expect(st.radius.cols[st.index.get("uav-1")!][0]).toBe(2.5);
    expect(Number.isNaN(st.radius.cols[st.index.get("uav-3")!][0])).toBe(true);
    expect(st.minSep.cols[0][0]).toBe(80);
  });

  it("keeps each event once when the history and the feed overlap", () => {
    const st = new Store(() => 0);
    const e = { type: "mission.started", mission_id: "m-1", detail: { n: 4 }, t_s: 0, stamp_ns: 17 };
    st.applyEvent(e);
    st.applyEvent({ ...e, detail: { n: 4 } });
    st.applyEvent({ ...e, stamp_ns: 18 });
    expect(st.events.map((x) => x.stamp_ns)).toEqual([17, 18]);
  });

  it("applies 20 frames of 1000 UAVs: one row per UAV, each at its newest sample, trails bounded", () => {
    // how fast is bench/dashboard.py's business (frame times in a real Chromium), not a timed assertion here
    const st = new Store(() => 0);
    const pos = (i: number, k: number): [number, number] => [300 * Math.cos(i + k * 0.01), 300 * Math.sin(i + k * 0.01)];
    const frames = Array.from({ length: 20 }, (_, k) =>
      stateColumns(Array.from({ length: 1000 }, (_, i) => sample(`uav-${i}`, k * 0.1, ...pos(i, k)))),
    );
    for (const f of frames) st.applyState(f);
    expect(st.ids.length).toBe(1000);
    expect(new Set(st.ids).size).toBe(1000);
    for (const i of [0, 499, 999]) {
      const row = st.ids.indexOf(`uav-${i}`);
      expect(st.trailPoint(row, 0)).toEqual(pos(i, 19).map((v) => expect.closeTo(v, 3)));
      expect(st.trailPoint(row, TRAIL)).toBeNull();
    }
  });
});

describe("measured target", () => {
  it("keeps the live metrics' measured target and its track, one point per new t_s", () => {
    const st = new Store(() => 0);
    st.applyMetrics({ t_s: 1, target: null });
    expect(st.measured).toBeNull();
    const tgt = (t: number, x: number) => ({ target_id: "target-1", t_s: t, x_m: x, y_m: 2, vx_mps: 5, vy_mps: 0, offset_m: 1.5, age_s: 0.1 });
    st.applyMetrics({ t_s: 1, target: tgt(1, 10) });
    st.applyMetrics({ t_s: 1.1, target: tgt(1, 10) }); // the same measurement again
    st.applyMetrics({ t_s: 1.2, target: tgt(1.2, 11) });
    expect(st.measured).toMatchObject({ target_id: "target-1", x: 11, y: 2, vx: 5, offset_m: 1.5 });
    expect(st.measuredTrack).toEqual([
      [10, 2],
      [11, 2],
    ]);
  });
});

describe("events held", () => {
  it("keeps the newest MAX_EVENTS of an alert storm, in store order, each once", async () => {
    const { MAX_EVENTS } = await import("../src/store");
    const st = new Store(() => 0);
    for (let id = 1; id <= 3300; id++) {
      const e = { id, type: id % 2 ? "alert.raised" : "alert.cleared", mission_id: "m-1", detail: { kind: "degraded", uav_ids: [`d-${id % 1000}`] }, t_s: id / 11, stamp_ns: id };
      st.applyEvent(e);
      if (id % 7 === 0) st.applyEvent(e); // the feed and a gap fill overlap
    }
    expect(MAX_EVENTS).toBe(1000);
    expect(st.events.length).toBe(1000);
    expect(st.events[0].id).toBe(2301);
    expect(st.events[999].id).toBe(3300);
    expect(st.lastEventId).toBe(3300);
  });
});
