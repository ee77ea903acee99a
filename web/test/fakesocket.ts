import type { SocketLike } from "../src/feed/ws";

/** A WebSocket stand-in: records what is sent; `open` delivers a `server_info`, `drop` a close. */
export class FakeSocket implements SocketLike {
  readyState = 0;
  onopen: SocketLike["onopen"] = null;
  onmessage: SocketLike["onmessage"] = null;
  onclose: SocketLike["onclose"] = null;
  onerror: SocketLike["onerror"] = null;
  sent: Record<string, unknown>[] = [];
  constructor(readonly url: string) {}
  send(d: string) {
    this.sent.push(JSON.parse(d));
  }
  close() {
    this.readyState = 3;
  }
  open(version = "1.0", extra: Record<string, unknown> = {}) {
    this.readyState = 1;
    this.onmessage?.({ data: JSON.stringify({ op: "server_info", version, capabilities: {}, ...extra }) });
  }
  drop(code: number, reason = "") {
    this.readyState = 3;
    this.onclose?.({ code, reason });
  }
}
