/**
 * What the feed worker posts to the page, and the parsing of a `state` frame into columns
 * (docs/api.md: `state` frames hold wire `uav_state` samples, docs/wire.md §3). Columns are
 * typed arrays, transferred, so the page never walks per-sample objects. Units: ENU metres,
 * radians from +x CCW, m/s, rad/s, mission seconds; a null field is NaN.
 */
import type { FeedStatus } from "./ws";

export interface StateColumns {
  n: number;
  ids: string[];
  modes: string[];
  /** Set by the feed worker (memo.ts): ids / modes are the previous frame's of this mission. */
  sameIds?: boolean;
  sameModes?: boolean;
  t_s: Float64Array;
  x_m: Float64Array;
  y_m: Float64Array;
  heading_rad: Float64Array;
  airspeed_mps: Float64Array;
  turn_rate_radps: Float64Array;
  range_m: Float64Array;
  bearing_rad: Float64Array;
  slot: Float64Array;
  degraded: Uint8Array;
}

export type WorkerOut =
  | { kind: "status"; status: FeedStatus }
  | { kind: "state"; mission_id: string; cols: StateColumns; bytes: number }
  | { kind: "event"; mission_id: string; event: Record<string, unknown> }
  | { kind: "metrics"; mission_id: string; metrics: Record<string, unknown> }
  | { kind: "dropped"; count: number; kinds: Record<string, number>; missions: Record<string, Record<string, number>> }
  | { kind: "station_event"; mission_id: string | null; event: Record<string, unknown> }
  | { kind: "info"; op: string; detail: string };

export type WorkerIn =
  | { cmd: "connect"; url: string; token: string }
  | { cmd: "station"; on: boolean }
  | { cmd: "subscribe"; mission_id: string; max_rate_hz: number }
  | { cmd: "unsubscribe"; mission_id: string }
  | { cmd: "close" };

const num = (v: unknown): number => (typeof v === "number" && Number.isFinite(v) ? v : NaN);

/** The samples of one `state` frame as columns; samples without a string `uav_id` are skipped. */
export function stateColumns(samples: unknown[]): StateColumns {
  const good = samples.filter(
    (s): s is Record<string, unknown> => typeof s === "object" && s !== null && typeof (s as { uav_id?: unknown }).uav_id === "string",
  );
  const n = good.length;
  const c: StateColumns = {
    n,
    ids: new Array<string>(n),
    modes: new Array<string>(n),
    t_s: new Float64Array(n),
    x_m: new Float64Array(n),
    y_m: new Float64Array(n),
    heading_rad: new Float64Array(n),
    airspeed_mps: new Float64Array(n),
    turn_rate_radps: new Float64Array(n),
    range_m: new Float64Array(n),
    bearing_rad: new Float64Array(n),
    slot: new Float64Array(n),
    degraded: new Uint8Array(n),
  };
  for (let i = 0; i < n; i++) {
    const s = good[i];
    c.ids[i] = s.uav_id as string;
    c.modes[i] = typeof s.mode === "string" ? s.mode : "?";
    c.t_s[i] = num(s.t_s);
    c.x_m[i] = num(s.x_m);
    c.y_m[i] = num(s.y_m);
    c.heading_rad[i] = num(s.heading_rad);
    c.airspeed_mps[i] = num(s.airspeed_mps);
    c.turn_rate_radps[i] = num(s.turn_rate_radps);
    c.range_m[i] = num(s.range_m);
    c.bearing_rad[i] = num(s.bearing_rad);
    c.slot[i] = num(s.slot);
    c.degraded[i] = s.degraded === true ? 1 : 0;
  }
  return c;
}

export function transferables(c: StateColumns): ArrayBuffer[] {
  return [c.t_s, c.x_m, c.y_m, c.heading_rad, c.airspeed_mps, c.turn_rate_radps, c.range_m, c.bearing_rad, c.slot, c.degraded].map(
    (a) => a.buffer as ArrayBuffer,
  );
}
