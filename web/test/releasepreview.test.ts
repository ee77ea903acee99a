import { describe, expect, it } from "vitest";
import type { Mission } from "../src/api";
import { fleetRows, filterRows } from "../src/fleetrows";
import { stateColumns } from "../src/feed/frames";
import { eigenWords, previewView, type ReleasePreview } from "../src/releasepreview";
import { Store } from "../src/store";

const RING3: ReleasePreview = {
  mission_id: "m-1", plan_version: 1, removed: ["uav-2"], outcome: "replanned", error: null, t_s: 42,
  slot_ids: ["uav-1", "uav-3", "uav-4"], theta_d_rad: (2 * Math.PI) / 3, theta_d_deg: 120,
  plans: [
    { uav_id: "uav-1", slot: 0, neighbour_ids: ["uav-4", "uav-3"], changes: true },
    { uav_id: "uav-3", slot: 1, neighbour_ids: ["uav-1", "uav-4"], changes: true },
    { uav_id: "uav-4", slot: 2, neighbour_ids: ["uav-3", "uav-1"], changes: false },
  ],
  graph: { kind: "ring", eigenvalues: [[1e-16, 0], [3, 0], [3.0000000001, -0]], has_spanning_tree: true },
  predicted_convergence: { lambda_min: 3, rate_per_s: 0.0167, multiplicity: 1, capture_s: 0, spacing_s: 283.4, total_s: 283.4,
    initial_error_max_deg: 40, stationary_target: true },
  prediction_from: "current positions",
};

function mission(uavs: [string, number][]): Mission {
  return { id: "m-1", name: "ring", state: "running", architecture: "ring", ordering: "ccw", target_id: "target-1", t0_ns: 1,
    time_scale: 1, spec: {}, uavs: uavs.map(([u, s]) => ({ uav_id: u, slot: s, neighbour_ids: [], spacing_deg: 360 / uavs.length,
      active: true, link: "active" as const })) };
}

describe("release preview", () => {
  it("says the survivors' order, θ_d before and after, the graph and the prediction", () => {
    const v = previewView(RING3, mission([["uav-1", 0], ["uav-2", 1], ["uav-3", 2], ["uav-4", 3]]));
    expect(v.lines[0]).toBe("After releasing uav-2: 3 UAVs in slot order uav-1 → uav-3 → uav-4.");
    expect(v.lines[1]).toBe("θ_d 90.0° → 120.0°.");
    expect(v.lines[2]).toBe("Graph: ring, Laplacian eigenvalues 0, 3, 3; spanning tree: yes.");
    expect(v.lines[3]).toMatch(/^predicted spacing convergence ≈ 283 s \(slowest mode λ = 3\.000.*, from current positions\.$/);
    expect(v.rows).toEqual([
      { uav: "uav-1", slot: "0", listensTo: "uav-4, uav-3", change: "new assignment" },
      { uav: "uav-3", slot: "1", listensTo: "uav-1, uav-4", change: "new assignment" },
      { uav: "uav-4", slot: "2", listensTo: "uav-3, uav-1", change: "unchanged" },
    ]);
    expect(v.warning).toBe(false);
  });
  it("names a chain's leader, a lost spanning tree, an abort and a failed re-plan", () => {
    const chain: ReleasePreview = { ...RING3, plans: [{ uav_id: "uav-1", slot: 0, neighbour_ids: [], changes: true }],
      slot_ids: ["uav-1"], theta_d_deg: 360, graph: { kind: "chain", eigenvalues: [[0, 0]], has_spanning_tree: false },
      predicted_convergence: null };
    const v = previewView(chain, null);
    expect(v.lines[1]).toBe("θ_d 360.0°.");
    expect(v.lines).toContain("One UAV left: no spacing to converge.");
    expect(v.rows[0].listensTo).toBe("— (leads)");
    expect(v.warning).toBe(true);
    const gone = previewView({ ...RING3, outcome: "aborted", slot_ids: [], plans: [], graph: null, removed: ["uav-1", "uav-2"] }, null, "returning");
    expect(gone).toEqual({ lines: ["Returning uav-1, uav-2 leaves no UAV: mission m-1 would be aborted."], rows: [], warning: true });
    const failed = previewView({ ...RING3, outcome: "replan_failed", error: "infeasible: x", graph: null, plans: [] }, null);
    expect(failed.lines[0]).toContain("would fail: infeasible: x");
    expect(failed.warning).toBe(true);
  });
  it("writes eigenvalues with 3 digits, zero as 0 and complex pairs with j", () => {
    expect(eigenWords([[-1e-12, 0], [0.5857864376, 0], [2, 1.5], [2, -1.5]])).toBe("0, 0.586, 2 ± 1.5j, 2 ± 1.5j");
  });
});

describe("fleet rows after a re-plan", () => {
  it("a UAV removed from the started formation has no slot (not its last state's) and is marked removed", () => {
    const st = new Store(() => 0);
    const s = (id: string, slot: number) => ({ kind: "uav_state", v: 1, uav_id: id, seq: 1, t_s: 1, stamp_ns: 0, x_m: 1, y_m: 1,
      z_m: 120, heading_rad: 0, airspeed_mps: 20, turn_rate_radps: 0, vx_mps: 0, vy_mps: 0, mode: "tracking", mission_id: "m-1",
      slot, degraded: false });
    st.applyState(stateColumns([s("uav-1", 0), s("uav-2", 1), s("uav-3", 2)]));
    // uav-2 was lost: the re-plan gave slot 1 to uav-3, uav-2's last state still says slot 1
    const rows = fleetRows(st, mission([["uav-1", 0], ["uav-3", 1]]), 0);
    expect(rows.map((r) => [r.id, r.slot, r.removed])).toEqual([["uav-1", 0, false], ["uav-2", NaN, true], ["uav-3", 1, false]]);
    expect(filterRows(rows, "removed").map((r) => r.id)).toEqual(["uav-2"]);
    // before a start (no formation yet) the slots come from the states and nobody is removed
    const draft = fleetRows(st, { ...mission([]), state: "draft" }, 0);
    expect(draft.map((r) => [r.slot, r.removed])).toEqual([[0, false], [1, false], [2, false]]);
  });
});
