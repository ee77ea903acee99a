import { describe, expect, it } from "vitest";
import { type Box, type Label, labelWords, MAX_LABELS, placeLabels } from "../src/labels";

const overlap = (a: Box, b: Box) => a[0] < b[0] + b[2] && b[0] < a[0] + a[2] && a[1] < b[1] + b[3] && b[1] < a[1] + a[3];
const width = (w: string) => w.length * 6.6;
const boxOf = (p: ReturnType<typeof placeLabels>[number]): Box => [p[5], p[6] - 11, width(labelWords(p[2], p[3], p[4])), 14];

describe("map labels keep clear of the map's own words", () => {
  it("never writes a lost UAV's word over the target's or r_d's, zoomed out", () => {
    // Zoomed out: 40 lost UAVs within 30 px of the target, whose words hold two boxes.
    const target: Box = [508, 505, 40, 16];
    const rd: Box = [560, 470, 70, 16];
    const labels: Label[] = Array.from({ length: 40 }, (_, i) => [500 + (i % 8) * 8, 480 + Math.floor(i / 8) * 10, `d-${i + 1}`, "lost", false]);
    const placed = placeLabels(labels, new Set(), [target, rd]);
    expect(placed.length).toBe(40); // every lost UAV's word shows
    const onReserved = placed.filter((p) => overlap(boxOf(p), target) || overlap(boxOf(p), rd));
    expect(onReserved.map((p) => p[2])).toEqual([]);
  });

  it("moves a must-show label to a free side before overlapping another", () => {
    const labels: Label[] = [
      [100, 100, "d-1", "lost", false],
      [101, 100, "d-2", "stale", false],
    ];
    const [a, b] = placeLabels(labels, new Set());
    expect([a[5], a[6]]).toEqual([111, 95]); // right of the glyph, above its centre line
    expect([b[5], b[6]]).toEqual([112, 117]); // the same side below: right-above is taken
    expect(overlap(boxOf(a), boxOf(b))).toBe(false);
  });

  it("drops an active label that would overlap a reserved box", () => {
    const placed = placeLabels([[100, 100, "d-7", "active", false]], new Set(), [[100, 80, 100, 30]]);
    expect(placed).toEqual([]);
  });

  it("places at most MAX_LABELS, the ranked ones first", () => {
    const many: Label[] = Array.from({ length: 1000 }, (_, i) => [i * 100, 0, `u${i}`, i === 999 ? "lost" : "active", false]);
    const placed = placeLabels(many, new Set());
    expect(placed.length).toBe(MAX_LABELS);
    expect(placed[0][2]).toBe("u999");
  });

  it("words name the link unless active, and degraded", () => {
    expect(labelWords("d-1", "active", false)).toBe("d-1");
    expect(labelWords("d-1", "lost", true)).toBe("d-1 · lost · degraded");
  });
});
