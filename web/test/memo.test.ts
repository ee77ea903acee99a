import { describe, expect, it } from "vitest";
import { stateColumns } from "../src/feed/frames";
import { ColumnMemo } from "../src/feed/memo";
import { Store } from "../src/store";

const frame = (t: number, modes: string[]) =>
  stateColumns(modes.map((mode, i) => ({ uav_id: `d-${i + 1}`, mode, t_s: t, x_m: 10 * i + t, y_m: -i, heading_rad: 0.5, airspeed_mps: 20, turn_rate_radps: 0.01 * i })));

describe("ids and modes sent once (memo.ts)", () => {
  it("a frame with the previous frame's ids and modes travels without them and comes back whole", () => {
    const worker = new ColumnMemo();
    const page = new ColumnMemo();
    const store = new Store(() => 1000);
    const modes = Array.from({ length: 1000 }, () => "tracking");
    const first = frame(0.1, modes);
    worker.shrink("m-1", first);
    expect([first.sameIds, first.sameModes, first.ids.length]).toEqual([false, false, 1000]);
    store.applyState(page.expand("m-1", first));
    const second = frame(0.2, modes);
    worker.shrink("m-1", second);
    expect([second.sameIds, second.sameModes, second.ids.length, second.modes.length]).toEqual([true, true, 0, 0]);
    const whole = page.expand("m-1", second);
    expect(whole.ids).toBe(first.ids); // the very array: the store skips its id lookups
    store.applyState(whole);
    expect(store.ids.length).toBe(1000);
    expect(store.x[999]).toBeCloseTo(9990.2, 9);
    expect(store.trailLen[999]).toBe(2);
    // one UAV changes mode: the modes travel again, the ids do not
    const third = frame(0.3, modes.map((m, i) => (i === 7 ? "hold" : m)));
    worker.shrink("m-1", third);
    expect([third.sameIds, third.sameModes]).toEqual([true, false]);
    store.applyState(page.expand("m-1", third));
    expect(store.modes[7]).toBe("hold");
    expect(store.turnSeries.length).toBe(3);
    expect(store.turnSeries.cols[999][2]).toBeCloseTo(9.99, 5);
  });

  it("another mission's frames keep their own memory; a reference to a frame never seen is refused", () => {
    const worker = new ColumnMemo();
    const a = frame(1, ["tracking", "tracking"]);
    worker.shrink("m-1", a);
    const b = frame(1, ["tracking", "tracking"]);
    worker.shrink("m-2", b);
    expect(b.sameIds).toBe(false);
    const c = frame(2, ["tracking", "tracking"]);
    worker.shrink("m-2", c);
    expect(() => new ColumnMemo().expand("m-2", c)).toThrow(/never got/);
  });

  it("a store reset forgets the lookups: the next frame's UAVs get indices again", () => {
    const page = new ColumnMemo();
    const store = new Store(() => 0);
    const f1 = page.expand("m-1", frame(0.1, ["tracking", "tracking", "tracking"]));
    store.applyState(f1);
    store.reset();
    const f2 = frame(0.2, ["tracking", "tracking", "tracking"]);
    f2.sameIds = true;
    f2.ids = [];
    store.applyState(page.expand("m-1", f2));
    expect(store.ids).toEqual(["d-1", "d-2", "d-3"]);
    expect(store.x[2]).toBeCloseTo(20.2, 9);
  });
});
