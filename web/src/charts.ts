/**
 * Live charts (uPlot; x = mission seconds, `scales.x.time = false`): radius error with its
 * ±1 m band, spacing error with its ±1° band (the convergence criterion of docs/api.md), airspeed
 * and turn rate against the spec's limits, minimum separation against the 50 m alert distance.
 * Up to 16 UAVs: one line each. Above: the min / median / max envelope across UAVs plus the
 * selected UAVs. Columns come from the store's Series; `update()` runs a few times a second.
 */
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { gapped, type Series } from "./series";
import type { Store } from "./store";

export const ENVELOPE_ABOVE = 16;
export const SEPARATION_ALERT_M = 50;
const PALETTE = ["#4fc3f7", "#ffb74d", "#81c784", "#e57373", "#ba68c8", "#fff176", "#4db6ac", "#f06292",
  "#aed581", "#7986cb", "#ff8a65", "#90a4ae", "#dce775", "#64b5f6", "#ffd54f", "#a1887f"];

export interface Limits {
  lines: number[];
  band?: [number, number];
}

interface Family {
  title: string;
  unit: string;
  series: (s: Store) => Series;
  perUav: boolean;
  limits: (spec: Record<string, unknown> | null) => Limits;
}

const num = (spec: Record<string, unknown> | null, k: string): number => {
  const v = spec?.[k];
  return typeof v === "number" ? v : NaN;
};

export const FAMILIES: Family[] = [
  { title: "radius error r − r_d", unit: "m", series: (s) => s.radius, perUav: true, limits: () => ({ lines: [], band: [-1, 1] }) },
  { title: "spacing error", unit: "°", series: (s) => s.spacing, perUav: true, limits: () => ({ lines: [], band: [-1, 1] }) },
  {
    title: "airspeed",
    unit: "m/s",
    series: (s) => s.speed,
    perUav: true,
    limits: (spec) => ({ lines: [num(spec, "airspeed_min_mps"), num(spec, "airspeed_max_mps")].filter(Number.isFinite) }),
  },
  {
    title: "turn rate",
    unit: "rad/s",
    series: (s) => s.turnSeries,
    perUav: true,
    limits: (spec) => {
      const w = num(spec, "turn_rate_max_radps");
      return { lines: Number.isFinite(w) ? [-w, w] : [] };
    },
  },
  { title: "minimum separation", unit: "m", series: (s) => s.minSep, perUav: false, limits: () => ({ lines: [SEPARATION_ALERT_M] }) },
];

export type WindowS = 60 | 300 | "all";

class Chart {
  private plot: uPlot | null = null;
  private layout = "";
  private seen = -1;
  constructor(
    readonly family: Family,
    readonly host: HTMLElement,
  ) {}

  update(store: Store, spec: Record<string, unknown> | null, win: WindowS, selected: string[], force: boolean): void {
    const s = this.family.series(store);
    const resized = this.host.clientWidth !== this.builtW || this.host.clientHeight !== this.builtH;
    if (!force && !resized && s.version === this.seen) return;
    this.seen = s.version;
    const n = this.family.perUav ? store.ids.length : 1;
    const envelope = this.family.perUav && n > ENVELOPE_ABOVE;
    const shown = envelope ? selected.filter((id) => store.index.has(id)).slice(0, 6) : [];
    const layout = `${envelope ? "env" : n}:${shown.join(",")}:${this.host.clientWidth}x${this.host.clientHeight}`;
    const from = win === "all" || !Number.isFinite(s.lastT()) ? 0 : s.firstIndex(s.lastT() - win);
    const to = s.length;
    const data: (number | null)[][] = [Array.from(s.t.subarray(from, to))];
    const labels: [string, string, number][] = [];
    if (!this.family.perUav) {
      data.push(gapped(s.cols[0] ?? new Float32Array(0), from, to));
      labels.push(["min separation", "#4fc3f7", 1.5]);
    } else if (envelope) {
      labels.push(["min", "#b0bec5", 1], ["median", "#4fc3f7", 2], ["max", "#b0bec5", 1]);
      for (const c of s.env) data.push(gapped(c, from, to));
      shown.forEach((id, k) => {
        data.push(gapped(s.cols[store.index.get(id)!] ?? new Float32Array(s.capacity).fill(NaN), from, to));
        labels.push([id, PALETTE[k % PALETTE.length], 1.5]);
      });
    } else {
      for (let i = 0; i < n; i++) {
        data.push(gapped(s.cols[i] ?? new Float32Array(s.capacity).fill(NaN), from, to));
        labels.push([store.ids[i], PALETTE[i % PALETTE.length], 1.5]);
      }
    }
    while (data.length - 1 < labels.length) data.push(new Array(to - from).fill(null));
    if (layout !== this.layout || !this.plot) {
      this.plot?.destroy();
      this.layout = layout;
      this.plot = this.make(labels, spec);
    }
    this.limits = this.family.limits(spec);
    this.plot.setData(data as uPlot.AlignedData);
    this.host.dataset.points = String(to - from); // what is drawn, for the status line and the browser tests
  }

  private limits: Limits = { lines: [] };
  private builtW = -1;
  private builtH = -1;

  private make(labels: [string, string, number][], spec: Record<string, unknown> | null): uPlot {
    this.limits = this.family.limits(spec);
    this.builtW = this.host.clientWidth;
    this.builtH = this.host.clientHeight;
    const width = Math.max(100, this.host.clientWidth - 4);
    const height = Math.max(80, this.host.clientHeight - 40);
    const opts: uPlot.Options = {
      title: `${this.family.title} (${this.family.unit})`,
      width,
      height,
      scales: { x: { time: false }, y: { range: (_u, lo, hi) => this.yRange(lo, hi) } },
      legend: { show: false },
      cursor: { drag: { x: false, y: false } },
      axes: [
        { stroke: "#b8c7d6", grid: { stroke: "#1e2b38" }, label: width < 170 ? "t (s)" : "mission time (s)", labelSize: 18, size: 30 }, // narrow: the chart bar says what t is
        { stroke: "#b8c7d6", grid: { stroke: "#1e2b38" }, size: 50 },
      ],
      series: [
        { label: "t (s)" },
        ...labels.map(([label, stroke, width]) => ({
          label, stroke, width, spanGaps: false, points: { show: false }, dash: label === "min" || label === "max" ? [4, 3] : undefined,
        })),
      ],
      hooks: { drawClear: [(u: uPlot) => this.drawLimits(u)] },
    };
    this.host.replaceChildren();
    return new uPlot(opts, [[]], this.host);
  }

  /** The data's range widened to show the band and the limit lines, plus 8 % margin. */
  private yRange(lo: number | null, hi: number | null): uPlot.Range.MinMax {
    const marks = [...this.limits.lines, ...(this.limits.band ?? [])];
    let a = Math.min(...(lo === null ? [] : [lo]), ...marks);
    let b = Math.max(...(hi === null ? [] : [hi]), ...marks);
    if (!Number.isFinite(a) || !Number.isFinite(b)) [a, b] = [0, 1];
    if (a === b) [a, b] = [a - 1, b + 1];
    const pad = (b - a) * 0.08;
    return [a - pad, b + pad];
  }

  /** The band and limit lines, under the series. */
  private drawLimits(u: uPlot): void {
    const ctx = u.ctx;
    const { left, top, width, height } = u.bbox;
    ctx.save();
    const b = this.limits.band;
    if (b) {
      const y0 = u.valToPos(b[1], "y", true);
      const y1 = u.valToPos(b[0], "y", true);
      ctx.fillStyle = "rgba(76, 175, 80, 0.14)";
      const ya = Math.max(top, Math.min(y0, y1));
      const yb = Math.min(top + height, Math.max(y0, y1));
      if (yb > ya) ctx.fillRect(left, ya, width, yb - ya);
    }
    ctx.strokeStyle = "rgba(229, 115, 115, 0.9)";
    ctx.setLineDash([6, 4]);
    ctx.lineWidth = 1.5;
    for (const v of this.limits.lines) {
      const y = u.valToPos(v, "y", true);
      if (y < top || y > top + height) continue;
      ctx.beginPath();
      ctx.moveTo(left, y);
      ctx.lineTo(left + width, y);
      ctx.stroke();
    }
    if (u.data[0].length === 0) {
      ctx.fillStyle = "#8a9bab";
      ctx.font = `${12 * devicePixelRatio}px system-ui, sans-serif`;
      ctx.textAlign = "center";
      ctx.fillText("no data yet", left + width / 2, top + height / 2);
    }
    ctx.restore();
  }
}

export class Charts {
  private charts: Chart[];
  win: WindowS = 60;
  private keyText = "";
  constructor(
    hosts: HTMLElement[],
    private readonly key: HTMLElement,
  ) {
    this.charts = FAMILIES.map((f, i) => new Chart(f, hosts[i]));
  }
  update(store: Store, spec: Record<string, unknown> | null, selected: string[], force = false): void {
    for (const c of this.charts) c.update(store, spec, this.win, selected, force);
    this.updateKey(store, selected);
  }

  /** How many charts there are (the render loop updates one per animation frame: `updateOne`). */
  get count(): number {
    return this.charts.length;
  }

  /** Chart `k` only (and the colour key with the first): spreads a refresh of the five over five frames. */
  updateOne(k: number, store: Store, spec: Record<string, unknown> | null, selected: string[]): void {
    this.charts[k % this.charts.length].update(store, spec, this.win, selected, false);
    if (k % this.charts.length === 0) this.updateKey(store, selected);
  }

  /** The colour key shared by the charts (one line per UAV, or the envelope and the selection). */
  private updateKey(store: Store, selected: string[]): void {
    const n = store.ids.length;
    const items: [string, string][] =
      n > ENVELOPE_ABOVE
        ? [["min / max (dashed)", "#b0bec5"], ["median", "#4fc3f7"], ...selected.filter((id) => store.index.has(id)).slice(0, 6).map((id, k): [string, string] => [id, PALETTE[k % PALETTE.length]])]
        : store.ids.map((id, i): [string, string] => [id, PALETTE[i % PALETTE.length]]);
    const text = items.map(([l, c]) => `${l}:${c}`).join("|");
    if (text === this.keyText) return;
    this.keyText = text;
    this.key.replaceChildren(
      ...items.map(([label, colour]) => {
        const s = document.createElement("span");
        s.className = "key";
        s.innerHTML = `<i style="background:${colour}"></i>`;
        s.append(label);
        return s;
      }),
    );
  }
  /** Points currently drawn per chart (for the status line and the tests). */
  points(store: Store): number[] {
    return FAMILIES.map((f) => f.series(store).length);
  }
}
