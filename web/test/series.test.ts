import { describe, expect, it } from "vitest";
import { envelope } from "../src/envelope";
import { gapped, Series } from "../src/series";

describe("envelope", () => {
  it("min, median and max, NaN left out; even counts average the middle pair", () => {
    expect(envelope([3, 1, 2])).toEqual([1, 2, 3]);
    expect(envelope([4, NaN, 1, 3, 2])).toEqual([1, 2.5, 4]);
    expect(envelope([-5])).toEqual([-5, -5, -5]);
    expect(envelope([NaN, NaN]).every(Number.isNaN)).toBe(true);
  });
  it("matches a sort-based reference on 1000 values", () => {
    const v = Array.from({ length: 1000 }, (_, i) => Math.sin(i * 1.7) * 100 + i * 0.01);
    const s = [...v].sort((a, b) => a - b);
    const [lo, med, hi] = envelope(v);
    expect(lo).toBe(s[0]);
    expect(hi).toBe(s[999]);
    expect(med).toBeCloseTo((s[499] + s[500]) / 2, 12);
  });
});

describe("Series", () => {
  it("keeps rows in time order with one column per UAV and the envelope", () => {
    const s = new Series(8);
    s.push(0.0, [1, 2, 3]);
    s.push(0.1, [2, NaN, 4]);
    expect(s.length).toBe(2);
    expect(Array.from(s.cols[1].subarray(0, 2))).toEqual([2, NaN]);
    expect(Array.from(s.env[1].subarray(0, 2))).toEqual([2, 3]);
    s.push(0.1, [5, 5, 5]); // same instant again: replaces the row
    expect(s.length).toBe(2);
    expect(s.cols[0][1]).toBe(5);
  });

  it("halves its rows when full, so the whole mission stays within capacity", () => {
    const s = new Series(8);
    for (let i = 0; i < 20; i++) s.push(i, [i]);
    expect(s.length).toBeLessThanOrEqual(8);
    expect(s.t[0]).toBe(0);
    expect(s.lastT()).toBe(19);
    expect(s.decimations).toBe(3); // full at 8 rows, halved to 4 (+1 new) at pushes 9, 13 and 17
    const t = Array.from(s.t.subarray(0, s.length));
    expect(t).toEqual([...t].sort((a, b) => a - b));
    expect(Array.from(s.cols[0].subarray(0, s.length))).toEqual(t); // values stay with their times
  });

  it("finds the first row of a window and hands uPlot null for gaps", () => {
    const s = new Series(64);
    for (let i = 0; i < 50; i++) s.push(i * 0.5, [i % 3 === 0 ? NaN : i]);
    expect(s.firstIndex(10)).toBe(20);
    expect(s.firstIndex(-1)).toBe(0);
    expect(s.firstIndex(1e9)).toBe(50);
    expect(gapped(s.cols[0], 0, 4)).toEqual([null, 1, 2, null]);
  });
});
