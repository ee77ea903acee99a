/**
 * The feed Web Worker: owns the WebSocket (FeedClient), parses every frame off the page's
 * thread, and posts status, state columns (transferred), events, metrics and `dropped` notices
 * to the page (frames.ts). The page sends connect / subscribe / unsubscribe / station / close.
 *
 * Login (docs/api.md "WebSocket", session.ts): the token as the `bearer.<token>` subprotocol,
 * or — for a token that is no valid subprotocol word — a one-use ticket fetched before each
 * connection. The token is never put in a URL.
 */
import { bearerProtocols, subprotocolSafe } from "../session";
import { stateColumns, transferables, type WorkerIn, type WorkerOut } from "./frames";
import { ColumnMemo } from "./memo";
import { CLOSE_UNAUTHORIZED, FactoryError, FeedClient, type SocketLike } from "./ws";

const post = (m: WorkerOut, transfer: ArrayBuffer[] = []): void => (self as unknown as Worker).postMessage(m, transfer);

let client: FeedClient | null = null;
let pinger: ReturnType<typeof setInterval> | null = null;
let station = false;
const memo = new ColumnMemo();

/** A socket logged in by a one-use ticket (`POST /api/v1/ws-tickets`, then `?ticket=`). */
async function ticketSocket(url: string, token: string): Promise<WebSocket> {
  const origin = url.replace(/^ws/, "http").replace(/\/api\/v1\/ws.*$/, "");
  let r: Response;
  try {
    r = await fetch(`${origin}/api/v1/ws-tickets`, { method: "POST", headers: { Authorization: `Bearer ${token}` }, cache: "no-store" });
  } catch (e) {
    throw new FactoryError(1006, `no ticket: the ground station did not answer (${String(e)})`);
  }
  if (!r.ok) {
    const body = (await r.json().catch(() => ({}))) as { detail?: string };
    throw new FactoryError(r.status === 401 ? CLOSE_UNAUTHORIZED : 1006, `no ticket: ${body.detail ?? `HTTP ${r.status}`}`);
  }
  const t = (await r.json()) as { ticket: string };
  return new WebSocket(`${url}?ticket=${encodeURIComponent(t.ticket)}`);
}

function onMessage(msg: Record<string, unknown>, bytes: number): void {
  switch (msg.op) {
    case "state": {
      const cols = stateColumns(Array.isArray(msg.samples) ? msg.samples : []);
      memo.shrink(String(msg.mission_id), cols);
      post({ kind: "state", mission_id: String(msg.mission_id), cols, bytes }, transferables(cols));
      break;
    }
    case "event":
      post({ kind: "event", mission_id: String(msg.mission_id), event: (msg.event ?? {}) as Record<string, unknown> });
      break;
    case "metrics":
      post({ kind: "metrics", mission_id: String(msg.mission_id), metrics: (msg.metrics ?? {}) as Record<string, unknown> });
      break;
    case "dropped":
      post({
        kind: "dropped",
        count: Number(msg.count) || 0,
        kinds: (msg.kinds ?? {}) as Record<string, number>,
        missions: (msg.missions ?? {}) as Record<string, Record<string, number>>,
      });
      break;
    case "station_event":
      post({ kind: "station_event", mission_id: typeof msg.mission_id === "string" ? msg.mission_id : null, event: (msg.event ?? {}) as Record<string, unknown> });
      break;
    default: // error, subscribed, pong, server_info and any op a later API adds
      post({ kind: "info", op: String(msg.op), detail: JSON.stringify(msg) });
      break;
  }
}

self.onmessage = (ev: MessageEvent<WorkerIn>) => {
  const m = ev.data;
  if (m.cmd === "connect") {
    client?.stop();
    let lastBytes = 0;
    const token = m.token;
    const watch = (ws: WebSocket): SocketLike => {
      ws.addEventListener("message", (e) => {
        lastBytes = typeof e.data === "string" ? e.data.length : 0;
      });
      return ws as unknown as SocketLike;
    };
    client = new FeedClient(
      m.url,
      (url) => (subprotocolSafe(token) ? watch(new WebSocket(url, bearerProtocols(token))) : ticketSocket(url, token).then(watch)),
      {
        status: (status) => post({ kind: "status", status }),
        message: (msg) => onMessage(msg, lastBytes),
      },
      { setTimeout: (fn, ms) => setTimeout(fn, ms), clearTimeout: (h) => clearTimeout(h as number) },
    );
    if (station) client.subscribeStation(true);
    client.start();
    if (pinger === null) pinger = setInterval(() => client?.ping(), 15_000);
  } else if (m.cmd === "subscribe") {
    client?.subscribe({ mission_id: m.mission_id, channels: ["state", "events", "metrics"], max_rate_hz: m.max_rate_hz });
  } else if (m.cmd === "station") {
    station = m.on;
    client?.subscribeStation(m.on);
  } else if (m.cmd === "unsubscribe") {
    client?.unsubscribe(m.mission_id);
  } else if (m.cmd === "close") {
    client?.stop();
    client = null;
  }
};
