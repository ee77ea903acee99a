/**
 * The live-feed connection (docs/api.md "WebSocket /api/v1/ws"): connect, resubscribe after
 * every reconnect, back off between attempts, and say honestly what state it is in.
 *
 * States: `connecting` (first attempt), `live` (server_info received), `reconnecting`
 * (attempt n, with why the last connection ended), `closed` (the server refused the token:
 * close code 4401, no retry; or the client closed). Mission subscriptions and the station
 * channel (`subscribe_station`) are sent again after every reconnect. `server_info`'s
 * `session_id` is in the live status: a new one means the server restarted (not merely a
 * reconnect). The socket is made by an injected factory,
 * so the logic runs against a fake socket in unit tests and inside the feed Web Worker in the
 * browser. Timers are injected too.
 */

export interface SocketLike {
  readyState: number;
  onopen: ((ev: unknown) => void) | null;
  onmessage: ((ev: { data: unknown }) => void) | null;
  onclose: ((ev: { code: number; reason: string }) => void) | null;
  onerror: ((ev: unknown) => void) | null;
  send(data: string): void;
  close(code?: number, reason?: string): void;
}

/** Makes the socket; may be asynchronous (a one-use ticket is fetched first). */
export type SocketFactory = (url: string) => SocketLike | Promise<SocketLike>;

export interface Timers {
  setTimeout(fn: () => void, ms: number): unknown;
  clearTimeout(handle: unknown): void;
}

export type FeedStatus =
  | { state: "connecting"; attempt: number }
  | { state: "live"; since_ms: number; version: string; session_id: string; server_time_ns: number }
  | { state: "reconnecting"; attempt: number; reason: string; retry_in_ms: number }
  | { state: "closed"; reason: string };

export interface Subscription {
  mission_id: string;
  channels: string[];
  max_rate_hz: number;
}

export const CLOSE_UNAUTHORIZED = 4401;

/** A factory's failure with the close code it stands for (4401: the token was refused: no retry). */
export class FactoryError extends Error {
  constructor(
    readonly code: number,
    message: string,
  ) {
    super(message);
  }
}

/** Words for a WebSocket close code (RFC 6455 §7.4 and the API's own 4401). */
export function closeReason(code: number, reason = ""): string {
  const known: Record<number, string> = {
    1000: "closed normally",
    1001: "the server is going away (shutdown or restart)",
    1006: "connection lost (no close frame: network or server down)",
    1008: "closed by the server: too many messages (more than 50 a second)",
    1009: "closed by the server: a message was too large",
    1011: "the server hit an internal error",
    1012: "the server is restarting",
    4401: "refused: missing or invalid token",
  };
  if (code === CLOSE_UNAUTHORIZED && reason && reason !== "unauthorized") return `refused: ${reason}`;
  const words = known[code] ?? `closed with code ${code}`;
  return reason && !words.includes(reason) ? `${words} (${reason})` : words;
}

/** Delay before reconnect attempt `attempt` (1-based): 0.5 s doubling, at most 10 s. */
export function backoffMs(attempt: number, baseMs = 500, maxMs = 10_000): number {
  return Math.min(maxMs, baseMs * 2 ** Math.max(0, attempt - 1));
}

export interface FeedHandlers {
  status(s: FeedStatus): void;
  message(msg: Record<string, unknown>): void;
}

export class FeedClient {
  private sock: SocketLike | null = null;
  private attempt = 0;
  private timer: unknown = null;
  private stopped = false;
  private readonly subs = new Map<string, Subscription>();
  private station = false;
  private lastError = "";

  constructor(
    private readonly url: string,
    private readonly factory: SocketFactory,
    private readonly handlers: FeedHandlers,
    private readonly timers: Timers,
    private readonly now: () => number = () => Date.now(),
  ) {}

  start(): void {
    this.stopped = false;
    this.open();
  }

  /** Subscribe (again) to a mission; sent now when live, and after every reconnect. */
  subscribe(sub: Subscription): void {
    this.subs.set(sub.mission_id, sub);
    if (this.isLive()) this.send({ op: "subscribe", ...sub });
  }

  unsubscribe(missionId: string): void {
    if (this.subs.delete(missionId) && this.isLive()) this.send({ op: "unsubscribe", mission_id: missionId });
  }

  /** The station channel (every mission's lifecycle, the fleet's uav.* news), kept across reconnects. */
  subscribeStation(on = true): void {
    if (this.station === on) return;
    this.station = on;
    if (this.isLive()) this.send({ op: on ? "subscribe_station" : "unsubscribe_station" });
  }

  subscriptions(): Subscription[] {
    return [...this.subs.values()];
  }

  ping(): void {
    if (this.isLive()) this.send({ op: "ping" });
  }

  stop(reason = "closed by the console"): void {
    this.stopped = true;
    if (this.timer !== null) this.timers.clearTimeout(this.timer);
    this.timer = null;
    const s = this.sock;
    this.sock = null;
    if (s) {
      s.onclose = null;
      s.onmessage = null;
      s.close(1000, "client closed");
    }
    this.handlers.status({ state: "closed", reason });
  }

  private live = false;

  private isLive(): boolean {
    return this.live && this.sock !== null && this.sock.readyState === 1;
  }

  private send(msg: Record<string, unknown>): void {
    this.sock?.send(JSON.stringify(msg));
  }

  private open(): void {
    this.timer = null;
    this.live = false;
    if (this.attempt === 0) this.handlers.status({ state: "connecting", attempt: 1 });
    let made: SocketLike | Promise<SocketLike>;
    try {
      made = this.factory(this.url);
    } catch (e) {
      this.lost(1006, String(e));
      return;
    }
    if (made instanceof Promise) {
      made.then(
        (s) => (this.stopped ? s.close(1000, "client closed") : this.attach(s)),
        (e: unknown) => this.lost(e instanceof FactoryError ? e.code : 1006, e instanceof Error ? e.message : String(e)),
      );
    } else this.attach(made);
  }

  private attach(s: SocketLike): void {
    this.sock = s;
    s.onmessage = (ev) => this.onMessage(ev.data);
    s.onerror = () => undefined; // the close event follows with the code
    s.onclose = (ev) => {
      if (this.sock === s) this.lost(ev.code, ev.reason);
    };
  }

  private onMessage(data: unknown): void {
    if (typeof data !== "string") return;
    let msg: Record<string, unknown>;
    try {
      msg = JSON.parse(data) as Record<string, unknown>;
    } catch {
      return;
    }
    if (msg.op === "server_info") {
      this.live = true;
      this.attempt = 0;
      this.lastError = "";
      this.handlers.status({
        state: "live",
        since_ms: this.now(),
        version: String(msg.version ?? ""),
        session_id: String(msg.session_id ?? ""),
        server_time_ns: Number(msg.server_time_ns ?? NaN),
      });
      if (this.station) this.send({ op: "subscribe_station" });
      for (const sub of this.subs.values()) this.send({ op: "subscribe", ...sub });
    } else if (msg.op === "error" && !this.live) {
      this.lastError = String(msg.detail ?? "");
    }
    this.handlers.message(msg);
  }

  private lost(code: number, reason: string): void {
    this.sock = null;
    this.live = false;
    if (this.stopped) return;
    const why = closeReason(code, this.lastError || reason);
    if (code === CLOSE_UNAUTHORIZED) {
      this.stopped = true;
      this.handlers.status({ state: "closed", reason: why });
      return;
    }
    this.attempt += 1;
    const delay = backoffMs(this.attempt);
    this.handlers.status({ state: "reconnecting", attempt: this.attempt, reason: why, retry_in_ms: delay });
    this.timer = this.timers.setTimeout(() => this.open(), delay);
  }
}
