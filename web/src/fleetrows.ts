/**
 * The fleet table's rows: one per UAV, from the store (newest state, link), the mission
 * (slot, neighbours) and the live metrics (r − r_d, spacing error); sorted and filtered.
 * A UAV the store still holds but that a re-plan took out of the started formation (lost,
 * released) is `removed`: no slot (its last state's slot belongs to someone else now).
 * Pure of the DOM, O(n log n) per refresh, run a few times a second, never per frame.
 */
import type { Link, Mission } from "./api";
import type { Store } from "./store";

export interface FleetRow {
  id: string;
  /** NaN: no slot (not in the formation flown now). */
  slot: number;
  neighbours: string;
  /** In the store but no longer in the started formation (a re-plan removed it). */
  removed: boolean;
  mode: string;
  link: Link;
  age_s: number;
  radius_error_m: number;
  spacing_error_deg: number;
  airspeed_mps: number;
  alerts: string;
}

export type SortKey = keyof FleetRow;
export interface SortSpec {
  key: SortKey;
  dir: 1 | -1;
}

const LINK_ORDER: Record<Link, number> = { active: 0, stale: 1, lost: 2 };

export function fleetRows(store: Store, mission: Mission | null, nowMs: number): FleetRow[] {
  const slots = new Map<string, { slot: number; neighbours: string[] }>();
  for (const u of mission?.uavs ?? []) slots.set(u.uav_id, { slot: u.slot, neighbours: u.neighbour_ids });
  const started = slots.size > 0; // before a start the formation is empty: the slots come from the states
  const m = store.metrics ?? {};
  const rerr = (m.radius_error_m ?? {}) as Record<string, number | null>;
  const serr = (m.spacing_error_deg ?? {}) as Record<string, number | null>;
  const alerted = store.alertedUavs();
  const out: FleetRow[] = [];
  for (let i = 0; i < store.ids.length; i++) {
    const id = store.ids[i];
    const plan = slots.get(id);
    const removed = started && plan === undefined;
    out.push({
      id,
      slot: plan?.slot ?? (!removed && Number.isFinite(store.slot[i]) ? store.slot[i] : NaN),
      neighbours: plan ? plan.neighbours.join(", ") : "",
      removed,
      mode: store.modes[i],
      link: store.link(i, nowMs),
      age_s: store.ageS(i, nowMs),
      radius_error_m: rerr[id] ?? NaN,
      spacing_error_deg: serr[id] ?? NaN,
      airspeed_mps: store.airspeed[i],
      alerts: (alerted.get(id) ?? []).join(", "),
    });
  }
  return out;
}

/** Rows whose id, mode, link, neighbours or alerts (or "removed") contain every word of `query` (case-blind). */
export function filterRows(rows: FleetRow[], query: string): FleetRow[] {
  const words = query.toLowerCase().split(/\s+/).filter(Boolean);
  if (words.length === 0) return rows;
  return rows.filter((r) => {
    const hay = `${r.id} ${r.mode} ${r.link} ${r.neighbours} ${r.alerts}${r.removed ? " removed" : ""}`.toLowerCase();
    return words.every((w) => hay.includes(w));
  });
}

function cmp(a: unknown, b: unknown): number {
  if (typeof a === "number" && typeof b === "number") {
    const an = Number.isNaN(a), bn = Number.isNaN(b);
    if (an || bn) return an === bn ? 0 : an ? 1 : -1; // no value sorts last
    return a - b;
  }
  return String(a).localeCompare(String(b), undefined, { numeric: true });
}

/** Sorted copy; NaN (no value) last whatever the direction; ties by id. */
export function sortRows(rows: FleetRow[], sort: SortSpec): FleetRow[] {
  const key = sort.key;
  return [...rows].sort((a, b) => {
    const va = key === "link" ? LINK_ORDER[a.link] : a[key];
    const vb = key === "link" ? LINK_ORDER[b.link] : b[key];
    const nanA = typeof va === "number" && Number.isNaN(va);
    const nanB = typeof vb === "number" && Number.isNaN(vb);
    const c = nanA || nanB ? cmp(va, vb) : sort.dir * cmp(va, vb);
    return c !== 0 ? c : cmp(a.id, b.id);
  });
}
