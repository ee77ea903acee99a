/**
 * Replay of a stored mission (docs/api.md "Replay frames"): the frames of
 * `GET .../telemetry/frames` over the whole stored span (paged by `next_since_s`), and what a
 * frame becomes for the store — `StateColumns` and a live-metrics-shaped dict — so the map,
 * charts and table show a replayed instant exactly as they show a live one.
 *
 * A frame holds the samples stored near its time; a UAV that published less often than the
 * frame step (a mission at time scale > 1) is absent from some frames. The state columns of a
 * frame hold only its own samples (so trails are the stored path), while its metrics use each
 * UAV's newest sample up to HOLD_S older, as the live monitor uses the newest state of each.
 *
 * Metrics of a frame (the definitions of server/live/monitor.py, CONTROL_SPEC §9, §12): radius
 * error `range_m − r_d` (or the distance from the spec's nominal target track when the sample has
 * no range); spacing error in slot order — ring: the gap ahead `wrap₂π(θ_{i+1} − θ_i) − 2π/n`,
 * chain: `wrap(θ_{i+1} − θ_i − θ_d)` for followers, none for the leader (last slot) — over the
 * slots the frame's samples name (a ring's only when they are distinct); airspeed;
 * the horizontal minimum separation (pairs, only up to MAX_SEP_UAVS UAVs). Units: ENU metres,
 * radians (degrees for the spacing error), mission seconds.
 */
import type { Api } from "./api";
import type { StateColumns } from "./feed/frames";

export const MAX_FRAMES = 20_000;
export const MAX_SEP_UAVS = 200;
export const HOLD_S = 1.0;
export const SPEEDS = [0.25, 0.5, 1, 2, 5, 10, 20, 50] as const;

export interface FramesPage {
  step_s: number;
  since_s: number | null;
  uav_ids: string[];
  t_s: number[];
  columns: Record<string, (number | string | boolean | null)[][]>;
  next_since_s: number | null;
  first_t_s: number | null;
  last_t_s: number | null;
}

export interface Plan {
  architecture: string;
  radius_m: number;
  /** θ_d of a chain (rad); a ring uses 2π/n. */
  spacing_rad: number;
  target: { x: number; y: number; vx: number; vy: number };
}

const TWO_PI = 2 * Math.PI;
const wrapPi = (a: number): number => a - TWO_PI * Math.floor((a + Math.PI) / TWO_PI);
const wrap2Pi = (a: number): number => a - TWO_PI * Math.floor(a / TWO_PI);
const num = (v: unknown): number => (typeof v === "number" && Number.isFinite(v) ? v : NaN);

/**
 * The frame step for a stored span: a multiple of 0.1 s (the UAVs' grid), about the UAVs' own
 * interval between samples (span × UAVs / samples), and coarse enough for at most MAX_FRAMES.
 */
export function stepFor(spanS: number, samples = 0, uavs = 0): number {
  if (!(spanS > 0)) return 0.1;
  const interval = samples > uavs && uavs > 0 ? (spanS * uavs) / (samples - uavs) : 0.1;
  const tenths = Math.max(1, Math.round(interval / 0.1), Math.ceil(spanS / 0.1 / (MAX_FRAMES - 1)));
  return Math.round(tenths) / 10;
}

export class ReplayData {
  ids: string[] = [];
  t: number[] = [];
  step = 0.1;
  cols: Record<string, (number | string | boolean | null)[][]> = {};
  /** Per UAV and frame: the frame whose sample is the UAV's newest there (-1: none within HOLD_S). */
  src: Int32Array[] = [];

  get length(): number {
    return this.t.length;
  }

  /** Append a page (its UAVs must be the same: they are the stored span's). */
  add(p: FramesPage): void {
    if (this.t.length === 0) {
      this.ids = p.uav_ids;
      this.step = p.step_s;
      for (const [name, perUav] of Object.entries(p.columns)) this.cols[name] = perUav.map((c) => [...c]);
    } else {
      for (const [name, perUav] of Object.entries(p.columns)) perUav.forEach((c, u) => this.cols[name][u].push(...c));
    }
    this.t.push(...p.t_s);
    this.indexSources();
  }

  private indexSources(): void {
    const n = this.t.length;
    const hold = Math.round(HOLD_S / this.step);
    this.src = this.ids.map((_, u) => {
      const out = new Int32Array(n).fill(-1);
      let last = -1;
      for (let k = 0; k < n; k++) {
        if (Number.isFinite(num(this.cols.x_m?.[u]?.[k]))) last = k;
        out[k] = last >= 0 && k - last <= hold ? last : -1;
      }
      return out;
    });
  }

  /** The frame at or just before mission time `t` (clamped to the span). */
  index(t: number): number {
    if (this.t.length === 0) return -1;
    const k = Math.floor((t - this.t[0]) / this.step + 1e-6);
    return Math.max(0, Math.min(this.t.length - 1, k));
  }

  private v(name: string, u: number, k: number): number {
    return num(this.cols[name]?.[u]?.[k]);
  }

  /** Frame k as the columns of a `state` frame (UAVs with a sample in it). */
  columnsAt(k: number): StateColumns {
    const present: number[] = [];
    for (let u = 0; u < this.ids.length; u++) if (Number.isFinite(this.v("x_m", u, k))) present.push(u);
    const n = present.length;
    const f = () => new Float64Array(n);
    const c: StateColumns = { n, ids: [], modes: [], t_s: f(), x_m: f(), y_m: f(), heading_rad: f(), airspeed_mps: f(), turn_rate_radps: f(), range_m: f(), bearing_rad: f(), slot: f(), degraded: new Uint8Array(n) };
    present.forEach((u, j) => {
      c.ids.push(this.ids[u]);
      const mode = this.cols.mode?.[u]?.[k];
      c.modes.push(typeof mode === "string" ? mode : "?");
      c.t_s[j] = this.t[k];
      c.x_m[j] = this.v("x_m", u, k);
      c.y_m[j] = this.v("y_m", u, k);
      c.heading_rad[j] = this.v("heading_rad", u, k);
      c.airspeed_mps[j] = this.v("airspeed_mps", u, k);
      c.turn_rate_radps[j] = this.v("turn_rate_radps", u, k);
      c.range_m[j] = this.v("range_m", u, k);
      c.bearing_rad[j] = this.v("bearing_rad", u, k);
      c.slot[j] = this.v("slot", u, k);
      c.degraded[j] = this.cols.degraded?.[u]?.[k] === true ? 1 : 0;
    });
    return c;
  }

  /** Frame k's metrics in the shape of the live metrics (module docstring). */
  metricsAt(k: number, plan: Plan): Record<string, unknown> {
    const t = this.t[k];
    const radius: Record<string, number | null> = {};
    const spacing: Record<string, number | null> = {};
    const speed: Record<string, number | null> = {};
    const bySlot: { id: string; slot: number; theta: number }[] = [];
    const xs: number[] = [];
    const ys: number[] = [];
    const tx = plan.target.x + plan.target.vx * t;
    const ty = plan.target.y + plan.target.vy * t;
    for (let u = 0; u < this.ids.length; u++) {
      const at = this.src[u]?.[k] ?? -1; // the UAV's newest sample up to HOLD_S old
      if (at < 0) continue;
      const x = this.v("x_m", u, at);
      const y = this.v("y_m", u, at);
      const id = this.ids[u];
      const r = this.v("range_m", u, at);
      radius[id] = (Number.isFinite(r) ? r : Math.hypot(x - tx, y - ty)) - plan.radius_m;
      const v = this.v("airspeed_mps", u, at);
      speed[id] = Number.isFinite(v) ? v : null;
      const b = this.v("bearing_rad", u, at);
      const slot = this.v("slot", u, at);
      if (Number.isFinite(slot)) bySlot.push({ id, slot, theta: Number.isFinite(b) ? b : Math.atan2(y - ty, x - tx) });
      xs.push(x);
      ys.push(y);
    }
    bySlot.sort((a, b) => a.slot - b.slot);
    // The slots of this instant (a re-plan changes them): a ring's gaps need them all, once each.
    const n = bySlot.length;
    const complete = n > 1 && new Set(bySlot.map((b) => b.slot)).size === n;
    bySlot.forEach((s, i) => {
      const next = bySlot[i + 1];
      if (plan.architecture === "ring") {
        const ahead = next ?? bySlot[0];
        spacing[s.id] = complete && n > 1 ? (wrapPi(wrap2Pi(ahead.theta - s.theta) - TWO_PI / n) * 180) / Math.PI : null;
      } else {
        spacing[s.id] = next ? (wrapPi(next.theta - s.theta - plan.spacing_rad) * 180) / Math.PI : null;
      }
    });
    let minSep: number | null = null;
    if (xs.length > 1 && xs.length <= MAX_SEP_UAVS) {
      let best = Infinity;
      for (let i = 0; i < xs.length; i++) for (let j = i + 1; j < xs.length; j++) best = Math.min(best, Math.hypot(xs[i] - xs[j], ys[i] - ys[j]));
      minSep = best;
    }
    return { t_s: t, radius_error_m: radius, spacing_error_deg: spacing, airspeed_mps: speed, min_separation_m: minSep };
  }
}

/** Every frame of a mission's stored span (pages followed by `next_since_s`); empty when nothing is stored. */
export async function loadReplay(api: Api, missionId: string): Promise<ReplayData> {
  const data = new ReplayData();
  const span = await api.span(missionId);
  if (span.first_t_s === null || span.last_t_s === null) return data;
  const step = stepFor(span.last_t_s - span.first_t_s, span.samples, span.uav_ids.length);
  let since: number | null = span.first_t_s;
  for (let page = 0; since !== null && page < 1000; page++) {
    const p: FramesPage = await api.frames(missionId, since, span.last_t_s, step);
    data.add(p);
    since = p.next_since_s;
  }
  return data;
}
