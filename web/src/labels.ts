/**
 * Where the map's UAV words go (canvas pixels, y down). Pure, no DOM: the map hands in every
 * visible UAV's glyph position and the boxes its own words already hold (the target's, r_d's,
 * the measured target's: `reserved`); it gets back at most MAX_LABELS labels with the point their
 * text starts at.
 *
 * Rules: every selected, lost, stale or degraded UAV is labelled (its word must show) — at the
 * first of eight places around its glyph (right-above, right-below, left-above, left-below, then
 * the same a row further out) that overlaps no reserved box and no label placed before it, else at
 * the first that overlaps no reserved box, else at the first inside the canvas, else right-above;
 * an active UAV only where its label overlaps nothing. The canvas edges count as reserved boxes
 * (when its size is given, `bounds`): a label never runs off the canvas while another side of its
 * glyph has room — at 1280x720 a lost UAV near the right edge had its word cut ("uav-4 · lo").
 * So zoomed out, a cluster of lost UAVs never writes over the target's or r_d's words.
 */
import type { Link } from "./api";

/** [glyph x, glyph y, UAV id, link, degraded]. */
export type Label = [number, number, string, Link, boolean];
/** A placed label: the Label, then where its text starts (x, baseline y). */
export type Placed = [number, number, string, Link, boolean, number, number];
/** A box on the canvas: x, y (top), width, height, px. */
export type Box = [number, number, number, number];

export const MAX_LABELS = 300;
/** Beyond the canvas edges: boxes far larger than any canvas. */
const FAR = 1e7;
export const LABEL_H = 14;
const CELL_W = 64;
const CELL_H = 16;

/** The words drawn for a UAV: its id, its link unless active, "degraded". */
export function labelWords(id: string, link: Link, degraded: boolean): string {
  return [id, link === "active" ? "" : link, degraded ? "degraded" : ""].filter(Boolean).join(" · ");
}

const overlaps = (a: Box, b: Box): boolean => a[0] < b[0] + b[2] && b[0] < a[0] + a[2] && a[1] < b[1] + b[3] && b[1] < a[1] + a[3];

/** A coarse spatial hash of boxes: overlap tests against the few boxes near one. */
class Occupancy {
  private cells = new Map<number, Box[]>();
  private keys(b: Box, visit: (k: number) => boolean | void): boolean {
    const x0 = Math.floor(b[0] / CELL_W), x1 = Math.floor((b[0] + b[2]) / CELL_W);
    const y0 = Math.floor(b[1] / CELL_H), y1 = Math.floor((b[1] + b[3]) / CELL_H);
    for (let gx = x0; gx <= x1; gx++) for (let gy = y0; gy <= y1; gy++) if (visit(gx * 100_003 + gy) === true) return true;
    return false;
  }
  hits(b: Box): boolean {
    return this.keys(b, (k) => (this.cells.get(k) ?? []).some((o) => overlaps(o, b)));
  }
  add(b: Box): void {
    this.keys(b, (k) => {
      const c = this.cells.get(k);
      if (c) c.push(b);
      else this.cells.set(k, [b]);
    });
  }
}

/** The four regions beyond a canvas of `width` x `height` px: a box overlaps one iff it is not wholly inside. */
export function edgeBoxes(width: number, height: number): Box[] {
  return [
    [-FAR, -FAR, FAR, 2 * FAR + height], // left of x = 0
    [width, -FAR, FAR, 2 * FAR + height], // right of x = width
    [-FAR, -FAR, 2 * FAR + width, FAR], // above y = 0
    [-FAR, height, 2 * FAR + width, FAR], // below y = height
  ];
}

/**
 * Labels for the map (module docstring). `size` is the glyph's half-size (px), `widthOf` the
 * width of a label's words (px; default: 6.6 px a character, the 12 px system font), `bounds`
 * the canvas's [width, height] (px; its edges are then reserved).
 */
export function placeLabels(
  labels: Label[],
  selected: Set<string>,
  reserved: Box[] = [],
  size = 5,
  widthOf: (words: string) => number = (w) => w.length * 6.6,
  bounds: [number, number] | null = null,
): Placed[] {
  const rank = (l: Label) => (selected.has(l[2]) ? 0 : l[3] === "lost" ? 1 : l[3] === "stale" ? 2 : l[4] ? 3 : 4);
  const ranked = labels.map((l) => [rank(l), l] as const).sort((a, b) => a[0] - b[0]);
  const taken = new Occupancy();
  const out: Placed[] = [];
  const edges = bounds ? edgeBoxes(bounds[0], bounds[1]) : [];
  const offCanvas = (b: Box) => edges.some((e) => overlaps(e, b));
  const hitsReserved = (b: Box) => offCanvas(b) || reserved.some((r) => overlaps(r, b));
  for (const [r, l] of ranked) {
    const [px, py, id, link, deg] = l;
    const w = widthOf(labelWords(id, link, deg));
    const right = px + size + 6;
    const left = px - size - 6 - w;
    const above = py - size;
    const below = py + size + LABEL_H - 2;
    const far = [above - LABEL_H, below + LABEL_H]; // a row further out, when the four next to the glyph are taken
    const spots: [number, number][] =
      r === 4 ? [[right, above]] : [[right, above], [right, below], [left, above], [left, below], [right, far[0]], [right, far[1]], [left, far[0]], [left, far[1]]];
    const boxes = spots.map(([x, y]): Box => [x, y - LABEL_H + 3, w, LABEL_H]);
    let k = boxes.findIndex((b) => !hitsReserved(b) && !taken.hits(b));
    if (k < 0 && r === 4) continue; // an active UAV's label only where it is free
    if (k < 0) k = boxes.findIndex((b) => !hitsReserved(b));
    if (k < 0) k = Math.max(0, boxes.findIndex((b) => !offCanvas(b)));
    taken.add(boxes[k]);
    out.push([px, py, id, link, deg, spots[k][0], spots[k][1]]);
    if (out.length >= MAX_LABELS) break;
  }
  return out;
}
