import { describe, expect, it } from "vitest";
import { backoffMs, closeReason, FeedClient, type FeedStatus } from "../src/feed/ws";
import { FakeSocket } from "./fakesocket";

function harness() {
  const sockets: FakeSocket[] = [];
  const statuses: FeedStatus[] = [];
  const messages: Record<string, unknown>[] = [];
  const timers: { fn: () => void; ms: number }[] = [];
  const client = new FeedClient(
    "ws://127.0.0.1/api/v1/ws?token=t",
    (url) => {
      const s = new FakeSocket(url);
      sockets.push(s);
      return s;
    },
    { status: (s) => statuses.push(s), message: (m) => messages.push(m) },
    { setTimeout: (fn, ms) => timers.push({ fn, ms }), clearTimeout: () => undefined },
    () => 1000,
  );
  return { client, sockets, statuses, messages, timers };
}

describe("FeedClient", () => {
  it("subscribes once live and again after every reconnect, with growing backoff", () => {
    const h = harness();
    h.client.subscribe({ mission_id: "m-1", channels: ["state"], max_rate_hz: 10 });
    h.client.start();
    expect(h.statuses.at(-1)).toEqual({ state: "connecting", attempt: 1 });
    expect(h.sockets[0].sent).toEqual([]); // not live yet: nothing sent
    h.sockets[0].open();
    expect(h.statuses.at(-1)).toMatchObject({ state: "live", version: "1.0" });
    expect(h.sockets[0].sent).toEqual([{ op: "subscribe", mission_id: "m-1", channels: ["state"], max_rate_hz: 10 }]);

    h.sockets[0].drop(1006);
    expect(h.statuses.at(-1)).toEqual({
      state: "reconnecting",
      attempt: 1,
      reason: "connection lost (no close frame: network or server down)",
      retry_in_ms: 500,
    });
    h.timers.shift()!.fn();
    h.sockets[1].drop(1001);
    expect(h.statuses.at(-1)).toMatchObject({ state: "reconnecting", attempt: 2, retry_in_ms: 1000 });
    h.timers.shift()!.fn();
    h.sockets[2].open("1.1");
    expect(h.sockets[2].sent).toEqual([{ op: "subscribe", mission_id: "m-1", channels: ["state"], max_rate_hz: 10 }]);
    // after a successful connection the attempt count starts again
    h.sockets[2].drop(1012);
    expect(h.statuses.at(-1)).toMatchObject({ state: "reconnecting", attempt: 1, retry_in_ms: 500 });
  });

  it("stops on 4401 with the server's reason and never retries", () => {
    const h = harness();
    h.client.start();
    h.sockets[0].readyState = 1;
    h.sockets[0].onmessage?.({ data: JSON.stringify({ op: "error", detail: "invalid token" }) });
    h.sockets[0].drop(4401, "unauthorized");
    expect(h.statuses.at(-1)).toEqual({ state: "closed", reason: "refused: invalid token" });
    expect(h.timers).toHaveLength(0);
  });

  it("unsubscribes while live and does not resubscribe that mission later", () => {
    const h = harness();
    h.client.start();
    h.sockets[0].open();
    h.client.subscribe({ mission_id: "m-1", channels: ["state"], max_rate_hz: 5 });
    h.client.subscribe({ mission_id: "m-2", channels: ["events"], max_rate_hz: 5 });
    h.client.unsubscribe("m-1");
    expect(h.sockets[0].sent.map((m) => [m.op, m.mission_id])).toEqual([
      ["subscribe", "m-1"],
      ["subscribe", "m-2"],
      ["unsubscribe", "m-1"],
    ]);
    h.sockets[0].drop(1006);
    h.timers.shift()!.fn();
    h.sockets[1].open();
    expect(h.sockets[1].sent.map((m) => m.mission_id)).toEqual(["m-2"]);
  });

  it("passes every parsed message on and ignores frames that are not JSON", () => {
    const h = harness();
    h.client.start();
    h.sockets[0].open();
    h.sockets[0].onmessage?.({ data: "{not json" });
    h.sockets[0].onmessage?.({ data: JSON.stringify({ op: "dropped", count: 3 }) });
    expect(h.messages.map((m) => m.op)).toEqual(["server_info", "dropped"]);
  });

  it("a client stop is final and says so", () => {
    const h = harness();
    h.client.start();
    h.sockets[0].open();
    h.client.stop();
    expect(h.statuses.at(-1)).toEqual({ state: "closed", reason: "closed by the console" });
    expect(h.timers).toHaveLength(0);
  });
});

describe("backoff and close reasons", () => {
  it("doubles from 0.5 s to at most 10 s", () => {
    expect([1, 2, 3, 4, 5, 6, 7].map((n) => backoffMs(n))).toEqual([500, 1000, 2000, 4000, 8000, 10000, 10000]);
  });
  it("names the close codes the server uses", () => {
    expect(closeReason(1008)).toContain("too many messages");
    expect(closeReason(1009)).toContain("too large");
    expect(closeReason(4999)).toBe("closed with code 4999");
  });
});
