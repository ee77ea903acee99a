/**
 * The console's one store: the network writes it (feed worker messages, REST answers), the
 * render loop and the panels read it. Holds the newest state per UAV (columns indexed by a
 * stable UAV index), a short trail per UAV (ring of TRAIL points, ENU metres), the chart
 * series (series.ts), events and the active alerts, and the feed's status.
 *
 * Link (STYLE "Liveness"): a UAV is *active*, *stale* after 1 s without a sample, *lost*
 * after 3 s, counted on this page's clock from the sample's arrival; the server's word
 * (uav.stale / uav.lost events, the mission's link) can only make it worse, never fresher, so
 * a stale UAV is never drawn as fresh. In a replay (`replayAt` set) the age is the replayed
 * mission time minus the sample's `t_s`.
 */
import type { Link, MissionEvent } from "./api";
import type { StateColumns } from "./feed/frames";
import type { FeedStatus } from "./feed/ws";
import { Series } from "./series";

export const TRAIL = 20;
export const STALE_MS = 1000;
export const LOST_MS = 3000;
/** Events held in the page: the newest 1000 (the panel shows 300; older ones stay in the station,
 * GET .../events). 5000 grew the JS heap by 2.4 MB in 5 minutes of an alert storm at 1000 UAVs
 * (~11 events/s, bench/dashboard.py 2026-12-17), +37 % after warm-up; 1000 is reached in 90 s. */
export const MAX_EVENTS = 1000;
const LINK_RANK: Record<Link, number> = { active: 0, stale: 1, lost: 2 };

export interface Alert {
  key: string;
  kind: string;
  uav_ids: string[];
  detail: string;
  raised_at_s: number;
}

export const TARGET_TRACK = 600;

export interface MeasuredTarget {
  target_id: string;
  t_s: number;
  x: number;
  y: number;
  vx: number;
  vy: number;
  offset_m: number;
  age_s: number;
}

export function alertKey(kind: string, uavIds: string[]): string {
  return `${kind}:${uavIds.join(",")}`;
}

function grow<T extends Float64Array | Float32Array | Uint8Array>(a: T, n: number, fill = NaN): T {
  if (a.length >= n) return a;
  const b = new (a.constructor as new (n: number) => T)(Math.max(n, a.length * 2));
  b.fill(fill as never);
  b.set(a as never);
  return b;
}

export class Store {
  ids: string[] = [];
  index = new Map<string, number>();
  x = new Float64Array(0);
  y = new Float64Array(0);
  heading = new Float64Array(0);
  airspeed = new Float64Array(0);
  turn = new Float64Array(0);
  t = new Float64Array(0);
  slot = new Float64Array(0);
  degraded = new Uint8Array(0);
  arrivedMs = new Float64Array(0);
  modes: string[] = [];
  serverLink: (Link | null)[] = [];
  /** Trails: TRAIL points per UAV, interleaved x,y, in a ring at `trailHead[i]`. */
  trail = new Float32Array(0);
  trailHead = new Uint8Array(0);
  trailLen = new Uint8Array(0);
  /** Samples taken per UAV since the store was reset (the trail layer draws what is new). */
  count = new Float64Array(0);

  target: { x: number; y: number } | null = null;
  /** The target's measured state (live metrics `target`; docs/api.md), null until the target is heard. */
  measured: MeasuredTarget | null = null;
  /** The measured track: its last TARGET_TRACK positions (ENU m), oldest first. */
  measuredTrack: [number, number][] = [];
  lastT = NaN;
  lastFrameMs = NaN;
  stateVersion = 0;
  fleetVersion = 0;
  /** Bumped by every reset (another mission shown): layers drawn from older data start again. */
  epoch = 0;

  radius = new Series();
  spacing = new Series();
  speed = new Series();
  turnSeries = new Series();
  minSep = new Series();
  metrics: Record<string, unknown> | null = null;

  events: MissionEvent[] = [];
  /** The newest store id among the events held (-1: none): where a gap fill starts (`after_id`). */
  lastEventId = -1;
  private eventKeys = new Set<string>();
  eventsVersion = 0;
  alerts = new Map<string, Alert>();

  feed: FeedStatus = { state: "closed", reason: "not signed in" };
  /** Replay (replaybar.ts): the mission time shown; links and ages are then judged on it, not on this page's clock. */
  replayAt: number | null = null;
  dropped = 0;
  framesDropped = 0;
  /** Events fetched by `after_id` after a reconnect or a `dropped` notice. */
  gapsFilled = 0;
  /** State frames applied since the store was made (bench/dashboard.py reads it; reset keeps counting). */
  stateFrames = 0;

  /** The ids array of the last state frame and each of its entries' UAV index (memo.ts: a frame
   * with the very same array skips the id lookups). */
  private frameIds: string[] | null = null;
  private frameIndex = new Int32Array(0);
  private turnRow = new Float64Array(0);

  constructor(private readonly now: () => number = () => performance.now()) {}

  /** Forget every UAV, series and event (another mission is shown). */
  reset(): void {
    const keep = { feed: this.feed, v: Math.max(this.fleetVersion, this.stateVersion, this.eventsVersion) + 1, epoch: this.epoch + 1, frames: this.stateFrames };
    Object.assign(this, new Store(this.now));
    this.feed = keep.feed;
    this.stateFrames = keep.frames;
    this.epoch = keep.epoch;
    this.fleetVersion = this.stateVersion = this.eventsVersion = keep.v;
  }

  private indexOf(id: string): number {
    let i = this.index.get(id);
    if (i !== undefined) return i;
    i = this.ids.length;
    this.ids.push(id);
    this.index.set(id, i);
    const n = i + 1;
    this.x = grow(this.x, n);
    this.y = grow(this.y, n);
    this.heading = grow(this.heading, n);
    this.airspeed = grow(this.airspeed, n);
    this.turn = grow(this.turn, n);
    this.t = grow(this.t, n);
    this.slot = grow(this.slot, n);
    this.arrivedMs = grow(this.arrivedMs, n);
    this.degraded = grow(this.degraded, n, 0);
    this.trail = grow(this.trail, n * TRAIL * 2);
    this.trailHead = grow(this.trailHead, n, 0);
    this.trailLen = grow(this.trailLen, n, 0);
    this.count = grow(this.count, n, 0);
    this.modes.push("?");
    this.serverLink.push(null);
    this.fleetVersion += 1;
    return i;
  }

  /** A `state` frame's columns: newest state per UAV, trails, target estimate, turn-rate series. */
  applyState(c: StateColumns): void {
    const now = this.now();
    let tx = 0;
    let ty = 0;
    let nt = 0;
    let tMax = -Infinity;
    if (c.ids !== this.frameIds || this.frameIndex.length < c.n) {
      if (this.frameIndex.length < c.n) this.frameIndex = new Int32Array(c.n);
      for (let k = 0; k < c.n; k++) this.frameIndex[k] = this.indexOf(c.ids[k]);
      this.frameIds = c.ids;
    }
    const rowLength = Math.max(this.ids.length, c.n);
    if (this.turnRow.length < rowLength) this.turnRow = new Float64Array(rowLength * 2);
    const turnRow = this.turnRow;
    turnRow.fill(NaN, 0, rowLength);
    for (let k = 0; k < c.n; k++) {
      const i = this.frameIndex[k];
      if (c.t_s[k] < this.t[i]) continue; // older than what we hold
      this.x[i] = c.x_m[k];
      this.y[i] = c.y_m[k];
      this.heading[i] = c.heading_rad[k];
      this.airspeed[i] = c.airspeed_mps[k];
      this.turn[i] = c.turn_rate_radps[k];
      this.t[i] = c.t_s[k];
      this.slot[i] = c.slot[k];
      this.degraded[i] = c.degraded[k];
      this.arrivedMs[i] = now;
      if (this.modes[i] !== c.modes[k]) {
        this.modes[i] = c.modes[k];
        this.fleetVersion += 1;
      }
      if (this.serverLink[i] !== null && this.serverLink[i] !== "active") this.serverLink[i] = null; // heard again
      const head = (this.trailHead[i] + 1) % TRAIL;
      this.trailHead[i] = head;
      this.trail[(i * TRAIL + head) * 2] = c.x_m[k];
      this.trail[(i * TRAIL + head) * 2 + 1] = c.y_m[k];
      if (this.trailLen[i] < TRAIL) this.trailLen[i] += 1;
      this.count[i] += 1;
      if (Number.isFinite(c.range_m[k]) && Number.isFinite(c.bearing_rad[k])) {
        tx += c.x_m[k] - c.range_m[k] * Math.cos(c.bearing_rad[k]);
        ty += c.y_m[k] - c.range_m[k] * Math.sin(c.bearing_rad[k]);
        nt += 1;
      }
      if (c.t_s[k] > tMax) tMax = c.t_s[k];
      turnRow[i] = c.turn_rate_radps[k];
    }
    if (nt > 0) this.target = { x: tx / nt, y: ty / nt };
    if (Number.isFinite(tMax)) {
      this.lastT = tMax;
      this.turnSeries.push(tMax, turnRow, this.ids.length);
    }
    this.lastFrameMs = now;
    this.stateVersion += 1;
    this.stateFrames += 1;
  }

  /** The `k`-th newest trail point of UAV `i` (k = 0: the newest), or null. */
  trailPoint(i: number, k: number): [number, number] | null {
    if (k >= this.trailLen[i]) return null;
    const j = (this.trailHead[i] - k + TRAIL) % TRAIL;
    return [this.trail[(i * TRAIL + j) * 2], this.trail[(i * TRAIL + j) * 2 + 1]];
  }

  /** Live metrics (docs/api.md "Live metrics"): per-UAV dicts become one row of each series. */
  applyMetrics(m: Record<string, unknown>): void {
    this.metrics = m;
    const t = Number(m.t_s);
    const row = (field: string): Float64Array => {
      const d = (m[field] ?? {}) as Record<string, number | null>;
      for (const id of Object.keys(d)) this.indexOf(id);
      const out = new Float64Array(this.ids.length).fill(NaN);
      for (const [id, v] of Object.entries(d)) if (typeof v === "number") out[this.index.get(id)!] = v;
      return out;
    };
    if (Number.isFinite(t)) {
      this.radius.push(t, row("radius_error_m"));
      this.spacing.push(t, row("spacing_error_deg"));
      this.speed.push(t, row("airspeed_mps"));
      const sep = typeof m.min_separation_m === "number" ? m.min_separation_m : NaN;
      this.minSep.push(t, [sep]);
    }
    this.applyMeasuredTarget(m.target);
    if (Array.isArray(m.alerts)) {
      this.alerts.clear();
      for (const a of m.alerts as Record<string, unknown>[]) this.noteAlert(a);
      this.eventsVersion += 1;
    }
  }

  private applyMeasuredTarget(v: unknown): void {
    if (!v || typeof v !== "object") return;
    const d = v as Record<string, unknown>;
    const n = (k: string) => (typeof d[k] === "number" ? (d[k] as number) : NaN);
    const t = n("t_s");
    if (!Number.isFinite(n("x_m")) || !Number.isFinite(n("y_m"))) return;
    const fresh = this.measured === null || t !== this.measured.t_s;
    this.measured = { target_id: String(d.target_id ?? "?"), t_s: t, x: n("x_m"), y: n("y_m"), vx: n("vx_mps"), vy: n("vy_mps"), offset_m: n("offset_m"), age_s: n("age_s") };
    if (fresh) {
      this.measuredTrack.push([this.measured.x, this.measured.y]);
      if (this.measuredTrack.length > TARGET_TRACK) this.measuredTrack.splice(0, this.measuredTrack.length - TARGET_TRACK);
      this.stateVersion += 1;
    }
  }

  private noteAlert(a: Record<string, unknown>): void {
    const ids = Array.isArray(a.uav_ids) ? (a.uav_ids as string[]) : [];
    const kind = String(a.kind ?? "?");
    const key = alertKey(kind, ids);
    this.alerts.set(key, { key, kind, uav_ids: ids, detail: String(a.detail ?? ""), raised_at_s: Number(a.raised_at_s ?? a.t_s) });
  }

  /** One mission event (WebSocket or `GET .../events`): history, alerts, the server's link word. */
  applyEvent(e: MissionEvent): void {
    // The history (GET), a gap fill and the feed overlap: each event once (by its store id when it has one).
    const key = typeof e.id === "number" ? `#${e.id}` : `${e.type}|${e.stamp_ns}|${e.t_s}|${JSON.stringify(e.detail ?? {})}`;
    if (this.eventKeys.has(key)) return;
    this.eventKeys.add(key);
    if (typeof e.id === "number" && e.id < this.lastEventId) {
      // a filled gap: keep the history in store order
      let j = this.events.length;
      while (j > 0 && !((this.events[j - 1].id ?? -1) < e.id)) j--;
      this.events.splice(j, 0, e);
    } else this.events.push(e);
    if (typeof e.id === "number" && e.id > this.lastEventId) this.lastEventId = e.id;
    if (this.events.length > MAX_EVENTS) {
      this.events.splice(0, this.events.length - MAX_EVENTS);
      if (this.eventKeys.size > 2 * MAX_EVENTS) this.eventKeys = new Set([...this.eventKeys].slice(-MAX_EVENTS));
    }
    const d = e.detail ?? {};
    if (e.type === "alert.raised" || e.type === "alert.updated") this.noteAlert(d);
    else if (e.type === "alert.cleared") this.alerts.delete(alertKey(String(d.kind), (d.uav_ids as string[]) ?? []));
    const uav = typeof d.uav_id === "string" ? d.uav_id : null;
    if (uav !== null && (e.type === "uav.stale" || e.type === "uav.lost" || e.type === "uav.active")) {
      const i = this.indexOf(uav);
      this.serverLink[i] = e.type === "uav.stale" ? "stale" : e.type === "uav.lost" ? "lost" : null;
      this.fleetVersion += 1;
    }
    this.eventsVersion += 1;
  }

  /** The link of UAV `i` now: the worse of its sample age and the server's word. */
  link(i: number, nowMs = this.now()): Link {
    const age = this.replayAt !== null ? (this.replayAt - this.t[i]) * 1000 : nowMs - this.arrivedMs[i];
    let l: Link = !Number.isFinite(age) || age > LOST_MS ? "lost" : age > STALE_MS ? "stale" : "active";
    const s = this.serverLink[i];
    if (s !== null && LINK_RANK[s] > LINK_RANK[l]) l = s;
    return l;
  }

  /** Seconds since UAV `i`'s last sample arrived (Infinity when never). */
  ageS(i: number, nowMs = this.now()): number {
    if (this.replayAt !== null) return Number.isFinite(this.t[i]) ? Math.max(0, this.replayAt - this.t[i]) : Infinity;
    const a = this.arrivedMs[i];
    return Number.isFinite(a) ? (nowMs - a) / 1000 : Infinity;
  }

  /** Count of UAVs by link now. */
  linkCounts(nowMs = this.now()): Record<Link, number> {
    const c: Record<Link, number> = { active: 0, stale: 0, lost: 0 };
    for (let i = 0; i < this.ids.length; i++) c[this.link(i, nowMs)] += 1;
    return c;
  }

  /** UAV ids that have an active alert, by kind. */
  alertedUavs(): Map<string, string[]> {
    const out = new Map<string, string[]>();
    for (const a of this.alerts.values()) for (const u of a.uav_ids) out.set(u, [...(out.get(u) ?? []), a.kind]);
    return out;
  }
}
