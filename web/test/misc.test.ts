import { describe, expect, it } from "vitest";
import { errorsByField, fieldsOf } from "../src/feasibility";
import { filterRows, sortRows, type FleetRow } from "../src/fleetrows";
import { allows, refusal, roleFromForbidden } from "../src/session";
import { Camera, niceLength } from "../src/view";
import { rowWindow } from "../src/virtual";

describe("rowWindow (virtual table)", () => {
  it("renders only the visible rows plus overscan for 1000 rows", () => {
    const w = rowWindow(2600, 300, 26, 1000, 4);
    expect(w.start).toBe(96);
    expect(w.end).toBe(100 + 13 + 4);
    expect(w.offsetPx).toBe(96 * 26);
    expect(w.totalPx).toBe(26000);
    expect(w.end - w.start).toBeLessThan(30);
  });
  it("clamps at both ends and handles empty lists", () => {
    expect(rowWindow(-50, 300, 26, 1000)).toMatchObject({ start: 0, offsetPx: 0 });
    const end = rowWindow(1e9, 300, 26, 1000);
    expect(end.end).toBe(1000);
    expect(end.start).toBeGreaterThan(980);
    expect(rowWindow(0, 300, 26, 0)).toEqual({ start: 0, end: 0, offsetPx: 0, totalPx: 0 });
    expect(rowWindow(0, 300, 26, 5)).toMatchObject({ start: 0, end: 5 });
  });
});

describe("feasibility errors next to their fields", () => {
  it("a field error goes to its loc, a §8 condition to every field it names", () => {
    expect(fieldsOf("standoff_radius_m", "Input should be greater than 0")).toEqual(["standoff_radius_m"]);
    expect(fieldsOf("uavs.0.position_m", "bad")).toEqual(["uavs"]);
    expect(fieldsOf("target.velocity_mps.1", "bad")).toEqual(["target.velocity_mps"]);
    const cond = "infeasible: (nominal_airspeed_mps + airspeed_delta_max_mps)/standoff_radius_m <= turn_rate_max_radps: on-circle turn rate 0.0833 > 0.05 rad/s";
    expect(fieldsOf("", cond).sort()).toEqual(["airspeed_delta_max_mps", "nominal_airspeed_mps", "standoff_radius_m", "turn_rate_max_radps"]);
    expect(fieldsOf("", "infeasible: |T| < v: target velocity minus wind: |T| = 30 m/s >= v = 20 m/s").sort()).toEqual([
      "nominal_airspeed_mps", "target.velocity_mps", "wind_mps"]);
    expect(fieldsOf("", "uavs[0] (a) starts within 1 m of the target")).toEqual(["uavs"]);
  });
  it("groups by field and keeps what names no field for the top", () => {
    const by = errorsByField([{ loc: "", msg: "Value error, something odd" }, { loc: "airspeed_max_mps", msg: "too big" }]);
    expect(by.get("")).toEqual(["something odd"]);
    expect(by.get("airspeed_max_mps")).toEqual(["too big"]);
  });
});

describe("roles", () => {
  it("reads the role from the API's 403 detail and orders roles", () => {
    expect(roleFromForbidden("role viewer may not GET /api/v1/tokens; needs admin")).toBe("viewer");
    expect(roleFromForbidden("role operator may not GET /api/v1/tokens; needs admin")).toBe("operator");
    expect(roleFromForbidden("something else")).toBeNull();
    expect(allows("operator", "viewer")).toBe(true);
    expect(allows("viewer", "operator")).toBe(false);
    expect(refusal("viewer", "operator")).toBe("needs the operator role; you are signed in as viewer");
    expect(refusal("admin", "operator")).toBe("");
    expect(refusal(null, "viewer")).toBe("sign in as viewer or above");
  });
});

describe("fleet rows", () => {
  const row = (id: string, over: Partial<FleetRow>): FleetRow => ({ id, slot: 0, neighbours: "", removed: false, mode: "tracking", link: "active",
    age_s: 0.1, radius_error_m: NaN, spacing_error_deg: NaN, airspeed_mps: 20, alerts: "", ...over });
  const rows = [row("uav-10", { slot: 2, link: "lost", radius_error_m: 3 }), row("uav-2", { slot: 0, radius_error_m: -1 }),
    row("uav-1", { slot: 1, link: "stale", alerts: "separation" })];
  it("sorts numbers numerically with no-value last in both directions, links by severity", () => {
    expect(sortRows(rows, { key: "radius_error_m", dir: 1 }).map((r) => r.id)).toEqual(["uav-2", "uav-10", "uav-1"]);
    expect(sortRows(rows, { key: "radius_error_m", dir: -1 }).map((r) => r.id)).toEqual(["uav-10", "uav-2", "uav-1"]);
    expect(sortRows(rows, { key: "id", dir: 1 }).map((r) => r.id)).toEqual(["uav-1", "uav-2", "uav-10"]);
    expect(sortRows(rows, { key: "link", dir: -1 }).map((r) => r.link)).toEqual(["lost", "stale", "active"]);
  });
  it("filters on every word", () => {
    expect(filterRows(rows, "stale").map((r) => r.id)).toEqual(["uav-1"]);
    expect(filterRows(rows, "tracking separation").map((r) => r.id)).toEqual(["uav-1"]);
    expect(filterRows(rows, "  ").length).toBe(3);
  });
});

describe("camera", () => {
  it("maps ENU metres to pixels (y up on the ground, down on screen) and back", () => {
    const c = new Camera();
    c.resize(800, 600);
    c.fit(-300, -300, 300, 300, 0);
    expect(c.scale).toBe(1);
    expect(c.sx(300)).toBe(700);
    expect(c.sy(300)).toBe(0);
    expect(c.wx(c.sx(123))).toBeCloseTo(123, 9);
    c.zoomAt(2, 700, 0); // the world point under the cursor stays put
    expect(c.sx(300)).toBeCloseTo(700, 9);
    expect(c.sy(300)).toBeCloseTo(0, 9);
  });
  it("zooms out, never in, to keep points on the canvas around its centre (follow target)", () => {
    const c = new Camera();
    c.resize(1920, 900);
    c.fit(-450, -450, 450, 450, 40); // the 300 m circle with a margin, at 1920 x 900: 0.911 px/m
    const ring = [-300, 0, 300, 0, 0, -300, 0, 300];
    const before = c.scale;
    expect(c.include(ring)).toBe(false); // already inside: untouched
    expect(c.scale).toBe(before);
    c.resize(1280, 480); // the map at 1280 x 720: 300 m is 273 px, more than the 216 px half-height
    const inside = () => [0, 2, 4, 6].every((k) => Math.abs(c.sx(ring[k]) - 640) <= 640 - 24 + 1e-9 && Math.abs(c.sy(ring[k + 1]) - 240) <= 240 - 24 + 1e-9);
    expect(inside()).toBe(false); // centring on the target alone leaves the circle's top and bottom off
    const v = c.version;
    expect(c.include(ring)).toBe(true);
    expect(inside()).toBe(true);
    expect(c.scale).toBeCloseTo(216 / 300, 9); // just enough: the tightest side touches the margin
    expect(c.version).toBe(v + 1);
    expect([c.cx, c.cy]).toEqual([0, 0]); // the centre stays on the target
    c.zoomAt(1.5); // the operator zooms in: at the target's centre the ring no longer fits (map.zoom stops following)
    expect(c.fitScale(ring, 24, 0, 0)).toBeCloseTo(216 / 300, 9);
    expect(c.fitScale(ring, 24, 0, 0)).toBeLessThan(c.scale);
    expect(c.fitScale(ring, 24, 600, 0)).toBeCloseTo(616 / 900, 9); // judged about another centre
    c.zoomAt(1 / 1.5);
    expect(c.include([NaN, 5, 9, Infinity, 1e9, 0])).toBe(true); // non-finite points skipped; a far one zooms out to the floor
    expect(c.scale).toBe(0.001);
  });
  it("picks 1-2-5 scale-bar lengths", () => {
    expect(niceLength(1, 120)).toBe(100);
    expect(niceLength(0.5, 120)).toBe(200);
    expect(niceLength(0.2, 120)).toBe(500);
  });
});

describe("map labels", async () => {
  const { placeLabels } = await import("../src/map");
  it("never hides a lost, stale or selected UAV's word behind an active one", () => {
    const labels: Parameters<typeof placeLabels>[0] = [
      [100, 100, "uav-a", "active", false],
      [102, 101, "uav-b", "lost", false],
      [104, 102, "uav-c", "stale", false],
      [400, 100, "uav-d", "active", false],
      [103, 100, "uav-e", "active", false],
    ];
    const ids = placeLabels(labels, new Set()).map((l) => l[2]);
    expect(ids).toContain("uav-b");
    expect(ids).toContain("uav-c");
    expect(ids).toContain("uav-d");
    expect(ids).not.toContain("uav-a"); // same cell as the lost one
    const sel = placeLabels(labels, new Set(["uav-e"])).map((l) => l[2]);
    expect(sel[0]).toBe("uav-e");
  });
  it("places at most 300", () => {
    const many: Parameters<typeof placeLabels>[0] = Array.from({ length: 2000 }, (_, i) => [i * 100, 0, `u${i}`, "active", false]);
    expect(placeLabels(many, new Set()).length).toBe(300);
  });
});
