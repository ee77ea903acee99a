/**
 * The feed Web Worker: owns the WebSocket (FeedClient), parses every frame off the page's
 * thread, and posts status, state columns (transferred), events, metrics and `dropped` notices
 * to the page (frames.ts). The page sends connect / subscribe / unsubscribe / close.
 */
import { stateColumns, transferables, type WorkerIn, type WorkerOut } from "./frames";
import { FeedClient, type SocketLike } from "./ws";

const post = (m: WorkerOut, transfer: ArrayBuffer[] = []): void => (self as unknown as Worker).postMessage(m, transfer);

let client: FeedClient | null = null;
let pinger: ReturnType<typeof setInterval> | null = null;

function onMessage(msg: Record<string, unknown>, bytes: number): void {
  switch (msg.op) {
    case "state": {
      const cols = stateColumns(Array.isArray(msg.samples) ? msg.samples : []);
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
      post({ kind: "dropped", count: Number(msg.count) || 0 });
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
    client = new FeedClient(
      m.url,
      (url) => {
        const ws = new WebSocket(url);
        ws.addEventListener("message", (e) => {
          lastBytes = typeof e.data === "string" ? e.data.length : 0;
        });
        return ws as unknown as SocketLike;
      },
      {
        status: (status) => post({ kind: "status", status }),
        message: (msg) => onMessage(msg, lastBytes),
      },
      { setTimeout: (fn, ms) => setTimeout(fn, ms), clearTimeout: (h) => clearTimeout(h as number) },
    );
    client.start();
    if (pinger === null) pinger = setInterval(() => client?.ping(), 15_000);
  } else if (m.cmd === "subscribe") {
    client?.subscribe({ mission_id: m.mission_id, channels: ["state", "events", "metrics"], max_rate_hz: m.max_rate_hz });
  } else if (m.cmd === "unsubscribe") {
    client?.unsubscribe(m.mission_id);
  } else if (m.cmd === "close") {
    client?.stop();
    client = null;
  }
};
