/**
 * Time series for the charts: one time column (mission seconds) and one value column per UAV
 * (Float32, NaN = no value), plus the min / median / max envelope across UAVs at each time.
 * Bounded memory: when `capacity` rows are full, every other row is dropped (the whole mission
 * stays, at half the resolution), so "all" is honest about what it shows. The charts ask
 * `window(fromT)` for columns; nothing hands out per-point objects.
 */
import { envelopeInto } from "./envelope";

export class Series {
  t: Float64Array;
  cols: Float32Array[] = [];
  readonly env: [Float32Array, Float32Array, Float32Array];
  length = 0;
  /** How many times rows were halved (the time step is 2^decimations times finer before). */
  decimations = 0;
  version = 0;
  private scratch = new Float64Array(16);

  constructor(readonly capacity = 2048) {
    this.t = new Float64Array(capacity);
    this.env = [new Float32Array(capacity), new Float32Array(capacity), new Float32Array(capacity)];
  }

  private column(k: number): Float32Array {
    while (this.cols.length <= k) this.cols.push(new Float32Array(this.capacity).fill(NaN));
    return this.cols[k];
  }

  /** Append one row at mission time `t_s`; `values[k]` is UAV k's value (NaN: none). A time not
   * after the last row's replaces that row (a repeated metrics frame). */
  push(t_s: number, values: ArrayLike<number>, count = values.length): void {
    if (!Number.isFinite(t_s)) return;
    let row = this.length;
    if (row > 0 && t_s <= this.t[row - 1]) row -= 1;
    else if (row === this.capacity) {
      this.halve();
      row = this.length;
    }
    this.t[row] = t_s;
    for (let k = 0; k < count; k++) this.column(k)[row] = values[k];
    for (let k = count; k < this.cols.length; k++) this.cols[k][row] = NaN;
    if (this.scratch.length < count) this.scratch = new Float64Array(count * 2);
    const [lo, med, hi] = envelopeInto(values, count, this.scratch);
    this.env[0][row] = lo;
    this.env[1][row] = med;
    this.env[2][row] = hi;
    if (row === this.length) this.length += 1;
    this.version += 1;
  }

  private halve(): void {
    const keep = (src: Float32Array | Float64Array) => {
      for (let i = 0, j = 0; i < this.length; i += 2, j++) src[j] = src[i];
    };
    keep(this.t);
    for (const c of this.cols) keep(c);
    for (const c of this.env) keep(c);
    this.length = Math.ceil(this.length / 2);
    for (const c of this.cols) c.fill(NaN, this.length);
    this.decimations += 1;
  }

  /** Index of the first row with t >= fromT (binary search; rows are in time order). */
  firstIndex(fromT: number): number {
    let lo = 0;
    let hi = this.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.t[mid] < fromT) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }

  lastT(): number {
    return this.length ? this.t[this.length - 1] : NaN;
  }

  clear(): void {
    this.length = 0;
    this.decimations = 0;
    for (const c of this.cols) c.fill(NaN);
    this.version += 1;
  }
}

/** A plain array for uPlot with null for NaN (a gap), from `from` to the end. */
export function gapped(col: Float32Array | Float64Array, from: number, to: number): (number | null)[] {
  const out = new Array<number | null>(to - from);
  for (let i = from; i < to; i++) {
    const v = col[i];
    out[i - from] = Number.isFinite(v) ? v : null;
  }
  return out;
}
