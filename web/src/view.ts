/**
 * The map's camera: local ENU metres (x east, y north) to canvas pixels (y down) and back,
 * pan, zoom about a point, fit a box, and a "nice" scale-bar length. Pure, no DOM.
 */
export class Camera {
  /** World point at the canvas centre (m, ENU) and pixels per metre. */
  cx = 0;
  cy = 0;
  scale = 0.5;
  width = 1;
  height = 1;
  version = 0;

  sx(x: number): number {
    return this.width / 2 + (x - this.cx) * this.scale;
  }
  sy(y: number): number {
    return this.height / 2 - (y - this.cy) * this.scale;
  }
  wx(px: number): number {
    return this.cx + (px - this.width / 2) / this.scale;
  }
  wy(py: number): number {
    return this.cy - (py - this.height / 2) / this.scale;
  }

  resize(w: number, h: number): void {
    if (w !== this.width || h !== this.height) {
      this.width = w;
      this.height = h;
      this.version += 1;
    }
  }

  centre(x: number, y: number): void {
    if (x !== this.cx || y !== this.cy) {
      this.cx = x;
      this.cy = y;
      this.version += 1;
    }
  }

  panPx(dx: number, dy: number): void {
    this.centre(this.cx - dx / this.scale, this.cy + dy / this.scale);
  }

  /** Zoom by `factor` keeping the world point under pixel (px, py) fixed; 1 mm/px .. 1 km/px. */
  zoomAt(factor: number, px = this.width / 2, py = this.height / 2): void {
    const wx = this.wx(px);
    const wy = this.wy(py);
    this.scale = Math.min(1000, Math.max(0.001, this.scale * factor));
    this.cx = wx - (px - this.width / 2) / this.scale;
    this.cy = wy + (py - this.height / 2) / this.scale;
    this.version += 1;
  }

  /**
   * The largest scale, at most the current one, at which every point of `xy` (flat [x, y, ...], m;
   * non-finite ones skipped) is at least `marginPx` inside the canvas centred on (cx, cy) (m; default:
   * the current centre).
   */
  fitScale(xy: ArrayLike<number>, marginPx = 24, cx = this.cx, cy = this.cy): number {
    const hw = Math.max(this.width / 2 - marginPx, 1);
    const hh = Math.max(this.height / 2 - marginPx, 1);
    let scale = this.scale;
    for (let k = 0; k + 1 < xy.length; k += 2) {
      const dx = Math.abs(xy[k] - cx), dy = Math.abs(xy[k + 1] - cy);
      if (!Number.isFinite(dx) || !Number.isFinite(dy)) continue;
      if (dx * scale > hw) scale = hw / dx;
      if (dy * scale > hh) scale = hh / dy;
    }
    return Math.max(0.001, scale);
  }

  /**
   * Zoom out (never in), keeping the centre, to {@link fitScale}; true if the scale changed. What
   * "follow target" uses so that centring on the target never leaves the formation off the canvas.
   */
  include(xy: ArrayLike<number>, marginPx = 24): boolean {
    const scale = this.fitScale(xy, marginPx);
    if (!(scale < this.scale)) return false;
    this.scale = scale;
    this.version += 1;
    return true;
  }

  /** Show the box [x0, x1] × [y0, y1] (m) with a margin of `marginPx` on every side. */
  fit(x0: number, y0: number, x1: number, y1: number, marginPx = 40): void {
    const w = Math.max(x1 - x0, 1);
    const h = Math.max(y1 - y0, 1);
    this.scale = Math.min((this.width - 2 * marginPx) / w, (this.height - 2 * marginPx) / h);
    if (!(this.scale > 0) || !Number.isFinite(this.scale)) this.scale = 0.5;
    this.cx = (x0 + x1) / 2;
    this.cy = (y0 + y1) / 2;
    this.version += 1;
  }
}

/** The largest 1, 2 or 5 × 10^k metres that spans at most `maxPx` pixels at `scale` px/m. */
export function niceLength(scale: number, maxPx = 120): number {
  const maxM = maxPx / scale;
  const p = 10 ** Math.floor(Math.log10(maxM));
  for (const m of [5, 2, 1]) if (m * p <= maxM) return m * p;
  return p;
}

export function formatMetres(m: number): string {
  const a = Math.abs(m);
  if (a >= 1000) return `${(m / 1000).toFixed(a >= 10000 ? 0 : 1)} km`;
  if (a >= 1 || a === 0) return `${Math.round(m)} m`;
  return `${m.toFixed(2)} m`;
}
