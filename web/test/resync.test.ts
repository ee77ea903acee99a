import { describe, expect, it } from "vitest";
import type { Api, Whoami } from "../src/api";
import { FactoryError, FeedClient, type FeedStatus } from "../src/feed/ws";
import { afterDropped, SessionWatch } from "../src/resync";
import { bearerProtocols, subprotocolSafe, whoami } from "../src/session";
import { Store } from "../src/store";
import { FakeSocket } from "./fakesocket";

const info = (s: FakeSocket, session: string) => s.open("1", { session_id: session, server_time_ns: 5e18 });

describe("SessionWatch", () => {
  it("tells the first connection, a reconnect to the same server and a restarted one", () => {
    const w = new SessionWatch();
    expect(w.words()).toBe("server session: –");
    expect(w.live("aaaaaaaa1111", 2_000_000_000, 1000)).toBe("first");
    expect(w.clockOffsetMs).toBe(1000);
    expect(w.live("aaaaaaaa1111", NaN, 5000)).toBe("reconnect");
    expect(w.restarts).toBe(0);
    expect(w.words()).toBe("server session aaaaaaaa");
    expect(w.live("bbbbbbbb2222", NaN, 9000)).toBe("restart");
    expect(w.words()).toBe("server session bbbbbbbb (restarted 1×)");
  });
});

describe("afterDropped", () => {
  it("fills the events gap only for the open mission's lost events", () => {
    const d = { count: 5, kinds: { state: 3, event: 2 }, missions: { "m-1": { state: 3 }, "m-2": { event: 2 } } };
    expect(afterDropped(d, "m-1")).toEqual({ fillEvents: false, reloadStation: false });
    expect(afterDropped(d, "m-2")).toEqual({ fillEvents: true, reloadStation: false });
    expect(afterDropped(d, null).fillEvents).toBe(false);
    // an older server without `missions`: any lost event fills the gap
    expect(afterDropped({ count: 1, kinds: { event: 1 }, missions: {} }, "m-1").fillEvents).toBe(true);
    expect(afterDropped({ count: 1, kinds: { station_event: 1 }, missions: {} }, "m-1").reloadStation).toBe(true);
  });
});

describe("session", () => {
  it("takes the role from whoami and refuses an unknown one", async () => {
    const api = (w: Whoami) => ({ whoami: async () => w }) as unknown as Api;
    await expect(whoami(api({ name: "x", role: "operator", token_id: "1" }))).resolves.toMatchObject({ role: "operator" });
    await expect(whoami(api({ name: "x", role: "root" as never, token_id: "1" }))).rejects.toThrow("unknown role");
  });
  it("uses the subprotocol only for a token that is a valid subprotocol word", () => {
    expect(subprotocolSafe("skr_ab12_Zx-9.~")).toBe(true);
    expect(subprotocolSafe("has space")).toBe(false);
    expect(subprotocolSafe("a,b")).toBe(false);
    expect(subprotocolSafe("")).toBe(false);
    expect(bearerProtocols("skr_1_x")).toEqual(["skyring.v1", "bearer.skr_1_x"]);
  });
});

describe("FeedClient station channel and async factory", () => {
  it("resubscribes the station channel after a reconnect and reports the session id", async () => {
    const socks: FakeSocket[] = [];
    const statuses: FeedStatus[] = [];
    const timers: (() => void)[] = [];
    const c = new FeedClient(
      "ws://h/api/v1/ws",
      async () => {
        const s = new FakeSocket("ws://h/api/v1/ws");
        socks.push(s);
        return s;
      },
      { status: (s) => statuses.push(s), message: () => undefined },
      { setTimeout: (fn) => timers.push(fn), clearTimeout: () => undefined },
    );
    c.subscribeStation(true);
    c.subscribe({ mission_id: "m-1", channels: ["state"], max_rate_hz: 10 });
    c.start();
    await Promise.resolve();
    info(socks[0], "s-1");
    expect(statuses.at(-1)).toMatchObject({ state: "live", session_id: "s-1", server_time_ns: 5e18 });
    expect(socks[0].sent.map((m) => m.op)).toEqual(["subscribe_station", "subscribe"]);
    socks[0].readyState = 3;
    socks[0].onclose?.({ code: 1006, reason: "" });
    timers.shift()!();
    await Promise.resolve();
    info(socks[1], "s-2");
    expect(socks[1].sent.map((m) => m.op)).toEqual(["subscribe_station", "subscribe"]);
    c.subscribeStation(false);
    expect(socks[1].sent.at(-1)).toEqual({ op: "unsubscribe_station" });
  });

  it("a refused ticket (FactoryError 4401) closes without retrying; other failures retry", async () => {
    const statuses: FeedStatus[] = [];
    const timers: (() => void)[] = [];
    let refuse = false;
    const c = new FeedClient(
      "ws://h/api/v1/ws",
      () => Promise.reject(refuse ? new FactoryError(4401, "no ticket: invalid token") : new Error("no ticket: network")),
      { status: (s) => statuses.push(s), message: () => undefined },
      { setTimeout: (fn) => timers.push(fn), clearTimeout: () => undefined },
    );
    c.start();
    await new Promise((r) => setTimeout(r, 0));
    expect(statuses.at(-1)).toMatchObject({ state: "reconnecting", attempt: 1 });
    refuse = true;
    timers.shift()!();
    await new Promise((r) => setTimeout(r, 0));
    expect(statuses.at(-1)).toEqual({ state: "closed", reason: "refused: no ticket: invalid token" });
    expect(timers).toHaveLength(0);
  });
});

describe("Store events by id", () => {
  it("keeps each event once and a filled gap in store order", () => {
    const st = new Store(() => 0);
    const ev = (id: number) => ({ id, type: "uav.joined", mission_id: "m-1", detail: { n: id }, t_s: id, stamp_ns: id });
    st.applyEvent(ev(1));
    st.applyEvent(ev(4));
    expect(st.lastEventId).toBe(4);
    for (const id of [2, 3, 4]) st.applyEvent(ev(id)); // the after_id=1 answer overlaps the feed
    expect(st.events.map((e) => e.id)).toEqual([1, 2, 3, 4]);
    st.applyEvent(ev(5));
    expect(st.events.map((e) => e.id)).toEqual([1, 2, 3, 4, 5]);
    expect(st.lastEventId).toBe(5);
  });
});
