import { describe, expect, it } from "vitest";
import { coalesced } from "../src/coalesce";

describe("coalesced refreshes", () => {
  it("runs once in flight and once more for any number of calls meanwhile, arguments merged", async () => {
    const seen: boolean[] = [];
    const gates: (() => void)[] = [];
    const refresh = coalesced(
      (withGraph: boolean) =>
        new Promise<void>((r) => {
          seen.push(withGraph);
          gates.push(r);
        }),
      (a, b) => a || b,
    );
    const first = refresh(false);
    const later = Array.from({ length: 50 }, (_, i) => refresh(i === 17));
    expect(seen).toEqual([false]); // one in flight
    gates[0]();
    await first;
    await Promise.resolve();
    expect(seen).toEqual([false, true]); // the 50 calls became one run, with the graph
    gates[1]();
    await Promise.all(later);
    expect(refresh.runs()).toBe(2);
  });

  it("a failed run releases its callers and the next call runs again", async () => {
    let n = 0;
    const refresh = coalesced(async () => {
      n += 1;
      if (n === 1) throw new Error("HTTP 503");
    }, () => undefined);
    await expect(refresh(undefined)).rejects.toThrow("HTTP 503");
    await refresh(undefined);
    expect(n).toBe(2);
  });
});
