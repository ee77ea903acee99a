import { describe, expect, it } from "vitest";
import { type Box, edgeBoxes, type Label, labelWords, MAX_LABELS, placeLabels } from "../src/labels";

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

  it("keeps a lost UAV's word inside the canvas at its right and bottom edges (1280x720)", () => {
    // uav-4 lost 20 px from the right edge of a 1280 x 560 map, uav-3 at its bottom-right corner
    const labels: Label[] = [
      [1260, 300, "uav-4", "lost", false],
      [1262, 552, "uav-3", "lost", true],
      [640, 4, "uav-1", "stale", false],
    ];
    const placed = placeLabels(labels, new Set(), [], 5, width, [1280, 560]);
    expect(placed.map((p) => p[2]).sort()).toEqual(["uav-1", "uav-3", "uav-4"]);
    for (const p of placed) {
      const [x, y, w, h] = boxOf(p);
      expect(x >= 0 && y >= 0 && x + w <= 1280 && y + h <= 560, `${p[2]} at ${[x, y, w, h]}`).toBe(true);
    }
    const uav4 = placed.find((p) => p[2] === "uav-4")!;
    expect(uav4[5]).toBeLessThan(1260); // left of its glyph: right-above would run off the edge
    // without the bounds the same word runs off the canvas: the test can tell
    const unbounded = placeLabels(labels, new Set(), [], 5, width).find((p) => p[2] === "uav-4")!;
    expect(boxOf(unbounded)[0] + boxOf(unbounded)[2]).toBeGreaterThan(1280);
  });

  it("an active UAV's label at the edge is dropped, not cut", () => {
    expect(placeLabels([[1275, 300, "d-9", "active", false]], new Set(), [], 5, width, [1280, 560])).toEqual([]);
    expect(placeLabels([[600, 300, "d-9", "active", false]], new Set(), [], 5, width, [1280, 560]).length).toBe(1);
  });

  it("when every side is taken, a must-show word still stays on the canvas", () => {
    // the map's own words fill every place round the glyph but one that runs off the top edge
    const glyph: Label = [40, 6, "uav-2", "lost", false];
    const cover: Box[] = [[0, 0, 1280, 60]]; // all eight places overlap it
    const [p] = placeLabels([glyph], new Set(), cover, 5, width, [1280, 560]);
    const [x, y, w, h] = boxOf(p);
    expect(x >= 0 && y >= 0 && x + w <= 1280 && y + h <= 560).toBe(true);
  });

  it("edge boxes overlap exactly the boxes not wholly inside the canvas", () => {
    const edges = edgeBoxes(100, 50);
    const off = (b: Box) => edges.some((e) => overlap(e, b));
    expect(off([0, 0, 100, 50])).toBe(false);
    expect(off([-1, 10, 10, 10])).toBe(true);
    expect(off([91, 10, 10, 10])).toBe(true);
    expect(off([10, -0.5, 10, 10])).toBe(true);
    expect(off([10, 41, 10, 10])).toBe(true);
  });

  it("words name the link unless active, and degraded", () => {
    expect(labelWords("d-1", "active", false)).toBe("d-1");
    expect(labelWords("d-1", "lost", true)).toBe("d-1 · lost · degraded");
  });
});
