import { describe, expect, it } from "vitest";
import { type FramesPage, MAX_FRAMES, type Plan, ReplayData, stepFor } from "../src/replay";
import { Store } from "../src/store";

const deg = Math.PI / 180;
const page = (t: number[], x: (number | null)[][], extra: Partial<FramesPage["columns"]> = {}): FramesPage => ({
  step_s: 0.5,
  since_s: t[0],
  uav_ids: x.map((_, u) => `uav-${u + 1}`),
  t_s: t,
  columns: { x_m: x, y_m: x.map((c) => c.map((v) => (v === null ? null : 0))), mode: x.map((c) => c.map(() => "tracking")), ...extra } as FramesPage["columns"],
  next_since_s: null,
  first_t_s: t[0],
  last_t_s: t.at(-1)!,
});

describe("replay frames", () => {
  it("picks a step that keeps the span within MAX_FRAMES, on the 0.1 s grid", () => {
    expect(stepFor(600)).toBeCloseTo(0.1);
    expect(stepFor(0)).toBeCloseTo(0.1);
    expect(Math.round(stepFor(10_000) * 10)).toBe(6); // 10 000 s / 0.6 s = 16 667 frames
    expect(10_000 / stepFor(10_000)).toBeLessThanOrEqual(MAX_FRAMES);
    // 4 UAVs that sent a sample every 0.5 s for 100 s (a mission at time scale 5): frames every 0.5 s
    expect(stepFor(100, 4 * 201, 4)).toBeCloseTo(0.5);
  });

  it("a frame's metrics hold each UAV's newest sample up to HOLD_S old; its state columns only its own", () => {
    const d = new ReplayData();
    const t = [0, 0.5, 1, 1.5, 2];
    d.add(page(t, [[1, null, null, null, null], [5, 6, 7, 8, 9]], { range_m: [[310, null, null, null, null], [300, 300, 300, 300, 300]] }));
    const plan: Plan = { architecture: "chain", radius_m: 300, spacing_rad: 0, target: { x: 0, y: 0, vx: 0, vy: 0 } };
    expect((d.metricsAt(2, plan).radius_error_m as Record<string, number>)["uav-1"]).toBe(10); // 1 s old: held
    expect((d.metricsAt(3, plan).radius_error_m as Record<string, number>)["uav-1"]).toBeUndefined(); // 1.5 s: gone
    expect(d.columnsAt(2).ids).toEqual(["uav-2"]);
  });

  it("joins pages, finds the frame of a time and gives the UAVs present as state columns", () => {
    const d = new ReplayData();
    d.add(page([0, 0.5], [[1, 2], [null, 20]]));
    d.add(page([1, 1.5], [[3, 4], [30, null]]));
    expect(d.length).toBe(4);
    expect([d.index(-5), d.index(0.49), d.index(0.5), d.index(1.2), d.index(99)]).toEqual([0, 0, 1, 2, 3]);
    const c0 = d.columnsAt(0);
    expect(c0.ids).toEqual(["uav-1"]);
    const c2 = d.columnsAt(2);
    expect(c2.ids).toEqual(["uav-1", "uav-2"]);
    expect([...c2.x_m]).toEqual([3, 30]);
    expect([...c2.t_s]).toEqual([1, 1]);
    expect(c2.modes).toEqual(["tracking", "tracking"]);
  });

  it("computes the live metrics' definitions for a frame: radius and ring / chain spacing errors", () => {
    const d = new ReplayData();
    // three UAVs on the 300 m circle at bearings 0, 100, 240 deg; slots 0, 1, 2
    const b = [0, 100, 240].map((a) => a * deg);
    const col = (f: (u: number) => number) => b.map((_, u) => [f(u)]);
    d.add(page([5], col((u) => 300 * Math.cos(b[u])), {
      y_m: col((u) => 300 * Math.sin(b[u])),
      bearing_rad: col((u) => b[u]),
      range_m: col((u) => 300 + u),
      slot: col((u) => u),
      airspeed_mps: col(() => 20),
    }));
    const ring: Plan = { architecture: "ring", radius_m: 300, spacing_rad: 120 * deg, target: { x: 0, y: 0, vx: 0, vy: 0 } };
    const m = d.metricsAt(0, ring) as Record<string, Record<string, number | null>>;
    expect(m.radius_error_m).toEqual({ "uav-1": 0, "uav-2": 1, "uav-3": 2 });
    expect(m.spacing_error_deg["uav-1"]).toBeCloseTo(-20); // gap 100 - 120
    expect(m.spacing_error_deg["uav-2"]).toBeCloseTo(20); // gap 140 - 120
    expect(m.spacing_error_deg["uav-3"]).toBeCloseTo(0); // closing gap 120
    const sep = (d.metricsAt(0, ring) as { min_separation_m: number }).min_separation_m;
    expect(sep).toBeCloseTo(2 * 300 * Math.sin((100 * deg) / 2), 6);
    const chain = d.metricsAt(0, { ...ring, architecture: "chain", spacing_rad: 90 * deg }) as Record<string, Record<string, number | null>>;
    expect(chain.spacing_error_deg["uav-1"]).toBeCloseTo(10); // 100 - 90
    expect(chain.spacing_error_deg["uav-2"]).toBeCloseTo(50); // 140 - 90
    expect(chain.spacing_error_deg["uav-3"]).toBeNull(); // the leader
  });

  it("a replayed store judges links on the replayed time, not on the page's clock", () => {
    const st = new Store(() => 1e9); // a page clock far from any arrival
    const d = new ReplayData();
    d.add(page([0, 0.5, 1, 1.5, 2], [[1, 2, 3, 4, 5], [1, null, null, null, null]]));
    st.replayAt = 0;
    st.applyState(d.columnsAt(0));
    st.replayAt = 2;
    st.applyState(d.columnsAt(4));
    expect(st.link(st.index.get("uav-1")!)).toBe("active");
    expect(st.link(st.index.get("uav-2")!)).toBe("stale"); // last heard 2 s of mission time ago
    expect(st.ageS(st.index.get("uav-2")!)).toBe(2);
  });
});
