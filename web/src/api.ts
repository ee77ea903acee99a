/**
 * REST client of the ground station's public API (docs/api.md): one function per route the
 * console uses, `Authorization: Bearer <token>` on each, every error turned into an ApiError
 * carrying the server's `{detail, code}` body. Units and frames are the API's (ENU metres,
 * radians from +x CCW, mission seconds `t_s`).
 */

import type { ReleasePreview } from "./releasepreview";
import type { FramesPage } from "./replay";

export type Role = "viewer" | "operator" | "admin";
export type MissionState = "draft" | "assigned" | "running" | "completed" | "aborted";
export type Link = "active" | "stale" | "lost";
export type UavOp = "hold" | "resume" | "return" | "release";

export interface MissionUav {
  uav_id: string;
  slot: number;
  neighbour_ids: string[];
  spacing_deg: number;
  active: boolean;
  link: Link | null;
}

export interface Mission {
  id: string;
  name: string;
  state: MissionState;
  architecture: string;
  ordering: string;
  target_id: string;
  t0_ns: number | null;
  time_scale: number;
  spec: Record<string, unknown>;
  uavs: MissionUav[];
}

export interface Graph {
  mission_id: string;
  slot_ids: string[];
  ids: string[];
  adjacency: number[][];
  in_degree: number[];
  laplacian: number[][];
  eigenvalues: [number, number][];
  has_spanning_tree: boolean;
  edges: [string, string][];
  architecture: string;
}

export interface MissionEvent {
  /** Store id (grows as events are stored); absent on an event an operation only emitted. */
  id?: number;
  type: string;
  mission_id: string | null;
  detail: Record<string, unknown>;
  t_s: number;
  stamp_ns: number;
}

export interface CommandResult {
  uav_id: string;
  op: string;
  outcome: "ok" | "refused" | "no_reply";
  reason: string;
  mode: string | null;
}

export interface Feasibility {
  feasible: boolean;
  errors: { loc: string; msg: string }[];
  warnings: string[];
  figures?: Record<string, number>;
  slot_order?: string[];
  spacing_deg?: number;
  predicted_convergence?: Prediction | null;
}

/** `predicted_convergence` of POST /feasibility (docs/control_laws.md "Predicted convergence"). */
export interface Prediction {
  lambda_min: number;
  rate_per_s: number;
  multiplicity: number;
  capture_s: number;
  spacing_s: number;
  total_s: number;
  initial_error_max_deg: number;
  stationary_target: boolean;
}

/** Words for a prediction: the total, the slowest mode, and whether the derivation covers the spec. */
export function predictionWords(p: Prediction | null | undefined): string {
  if (!p) return "";
  const guide = p.stationary_target ? "" : " (moving target or wind: a rough guide)";
  return `predicted spacing convergence ≈ ${p.total_s.toFixed(0)} s (slowest mode λ = ${p.lambda_min.toFixed(3)}, ${p.rate_per_s.toFixed(4)} 1/s${p.multiplicity > 1 ? `, ×${p.multiplicity}` : ""})${guide}`;
}

export interface Uav {
  uav_id: string;
  link: Link | null;
  mode: string | null;
  mission_id: string | null;
  missions: string[];
}

export interface Whoami {
  name: string;
  role: Role;
  token_id: string | null;
}

export interface Preset {
  name: string;
  duration_s: number;
  spec: Record<string, unknown>;
}

export interface WsTicket {
  ticket: string;
  expires_in_s: number;
  expires_at_ns: number;
}

export interface Readiness {
  ready: boolean;
  checks: Record<string, unknown>;
}

/** An HTTP error of the API: `status`, the stable `code` and the one-sentence `detail`. */
export class ApiError extends Error {
  constructor(
    readonly status: number,
    readonly code: string,
    readonly detail: string,
    readonly body: Record<string, unknown> = {},
  ) {
    super(`${status} ${code}: ${detail}`);
  }
}

export type FetchFn = (input: string, init?: RequestInit) => Promise<Response>;

/** The API at `base` (same origin by default), with the token read at each call. */
export class Api {
  constructor(
    private readonly token: () => string | null,
    private readonly base = "",
    private readonly fetchFn: FetchFn = (i, init) => fetch(i, init),
  ) {}

  async request<T>(method: string, path: string, body?: unknown, auth = true): Promise<T> {
    const headers: Record<string, string> = { Accept: "application/json" };
    const tok = this.token();
    if (auth && tok) headers.Authorization = `Bearer ${tok}`;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let r: Response;
    try {
      r = await this.fetchFn(this.base + path, {
        method,
        headers,
        body: body === undefined ? undefined : JSON.stringify(body),
        cache: "no-store",
      });
    } catch (e) {
      throw new ApiError(0, "network", `the ground station did not answer ${method} ${path} (${String(e)})`);
    }
    const text = await r.text();
    let data: unknown = null;
    if (text) {
      try {
        data = JSON.parse(text);
      } catch {
        data = { detail: text.slice(0, 200) };
      }
    }
    if (!r.ok) {
      const b = (data ?? {}) as Record<string, unknown>;
      const detail = typeof b.detail === "string" ? b.detail : `HTTP ${r.status}`;
      const code = typeof b.code === "string" ? b.code : `http_${r.status}`;
      throw new ApiError(r.status, code, detail, b);
    }
    return data as T;
  }

  missions(): Promise<{ missions: Mission[]; count: number }> {
    return this.request("GET", "/api/v1/missions?limit=1000");
  }
  mission(id: string): Promise<Mission> {
    return this.request("GET", `/api/v1/missions/${encodeURIComponent(id)}`);
  }
  createMission(spec: unknown, targetId: string): Promise<Mission> {
    return this.request("POST", `/api/v1/missions?target_id=${encodeURIComponent(targetId)}`, spec);
  }
  start(id: string, timeScale: number): Promise<{ mission: Mission; results: Record<string, CommandResult> }> {
    return this.request("POST", `/api/v1/missions/${encodeURIComponent(id)}/start`, { time_scale: timeScale });
  }
  abort(id: string): Promise<{ mission: Mission }> {
    return this.request("POST", `/api/v1/missions/${encodeURIComponent(id)}/abort`);
  }
  complete(id: string): Promise<{ mission: Mission }> {
    return this.request("POST", `/api/v1/missions/${encodeURIComponent(id)}/complete`);
  }
  deleteMission(id: string): Promise<null> {
    return this.request("DELETE", `/api/v1/missions/${encodeURIComponent(id)}`);
  }
  graph(id: string): Promise<Graph> {
    return this.request("GET", `/api/v1/missions/${encodeURIComponent(id)}/graph`);
  }
  /** A mission's events in time order; `afterId`: only those stored after that event (gap fill). */
  events(id: string, limit = 1000, afterId: number | null = null): Promise<{ events: MissionEvent[] }> {
    const after = afterId === null ? "" : `&after_id=${afterId}`;
    return this.request("GET", `/api/v1/missions/${encodeURIComponent(id)}/events?limit=${limit}${after}`);
  }
  uavs(): Promise<{ uavs: Uav[] }> {
    return this.request("GET", "/api/v1/uavs");
  }
  /** The stored time span of a mission's telemetry. */
  span(id: string): Promise<{ first_t_s: number | null; last_t_s: number | null; samples: number; uav_ids: string[] }> {
    return this.request("GET", `/api/v1/missions/${encodeURIComponent(id)}/telemetry/span`);
  }
  /** Aligned replay frames (one page: follow `next_since_s`). */
  frames(id: string, sinceS: number, untilS: number, stepS: number): Promise<FramesPage> {
    return this.request("GET", `/api/v1/missions/${encodeURIComponent(id)}/telemetry/frames?since_s=${sinceS}&until_s=${untilS}&step_s=${stepS}`);
  }
  whoami(): Promise<Whoami> {
    return this.request("GET", "/api/v1/whoami");
  }
  presets(): Promise<{ presets: Preset[] }> {
    return this.request("GET", "/api/v1/presets");
  }
  /** A one-use WebSocket ticket (valid 30 s), for a token that is not a valid subprotocol word. */
  wsTicket(): Promise<WsTicket> {
    return this.request("POST", "/api/v1/ws-tickets");
  }
  command(uavId: string, op: UavOp): Promise<CommandResult> {
    return this.request("POST", `/api/v1/uavs/${encodeURIComponent(uavId)}/commands`, { op });
  }
  /** What-if: the running mission's formation without `uavIds` (nothing is changed or sent). */
  releasePreview(id: string, uavIds: string[]): Promise<ReleasePreview> {
    return this.request("POST", `/api/v1/missions/${encodeURIComponent(id)}/release-preview`, { uav_ids: uavIds });
  }
  feasibility(spec: unknown): Promise<Feasibility> {
    return this.request("POST", "/api/v1/feasibility", spec);
  }
  tokens(): Promise<unknown> {
    return this.request("GET", "/api/v1/tokens");
  }
  /** `/readyz` (no token): 200 ready, 503 with `checks` naming the part that is not. */
  async readiness(): Promise<Readiness> {
    try {
      return await this.request<Readiness>("GET", "/readyz", undefined, false);
    } catch (e) {
      if (e instanceof ApiError && e.status === 503) return { ready: false, checks: (e.body.checks as Record<string, unknown>) ?? {} };
      throw e;
    }
  }
}
