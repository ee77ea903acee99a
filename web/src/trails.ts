/**
 * The map's trail layer: its own canvas under the map, drawn incrementally. Each state frame
 * fades the layer (destination-out, 1/TRAIL per frame) and strokes only the segments that are
 * new since the last update, per UAV, batched into one path per link colour; a pure translation
 * of the view (following the target) moves the pixels; only a zoom or a resize restrokes the
 * store's rings (TRAIL points per UAV, ENU metres). Restroking 1000 × 20-point trails every frame
 * is what this avoids.
 */
import type { Link } from "./api";
import type { Camera } from "./view";
import { TRAIL, type Store } from "./store";

const FADE = 1 / TRAIL;
const LINKS: Link[] = ["active", "stale", "lost"];

export class TrailLayer {
  private ctx: CanvasRenderingContext2D;
  private spare = document.createElement("canvas");
  private drawn = new Float64Array(0);
  private seenState = -1;
  private seenCamera = -1;
  private seenEpoch = -1;
  private last: { cx: number; cy: number; scale: number; w: number; h: number } | null = null;
  private residual: [number, number] = [0, 0];

  constructor(
    readonly canvas: HTMLCanvasElement,
    private readonly store: Store,
    private readonly camera: Camera,
    private readonly colours: Record<Link, string>,
  ) {
    this.ctx = canvas.getContext("2d")!;
  }

  /** Bring the layer up to date with the store and the camera. */
  update(nowMs: number, dpr: number): void {
    const s = this.store;
    const cam = this.camera;
    if (this.drawn.length < s.ids.length) {
      const d = new Float64Array(Math.max(s.ids.length, this.drawn.length * 2));
      d.set(this.drawn);
      this.drawn = d;
    }
    if (s.epoch !== this.seenEpoch) {
      this.drawn.fill(0);
      this.seenEpoch = s.epoch;
      this.seenCamera = -1; // restroke: nothing on the layer belongs to the new data
      this.last = null;
    }
    if (cam.version !== this.seenCamera) {
      const l = this.last;
      if (l && l.scale === cam.scale && l.w === cam.width && l.h === cam.height) {
        this.shift((l.cx - cam.cx) * cam.scale * dpr, (cam.cy - l.cy) * cam.scale * dpr);
      } else {
        this.restroke(nowMs, dpr);
      }
      this.seenCamera = cam.version;
      this.last = { cx: cam.cx, cy: cam.cy, scale: cam.scale, w: cam.width, h: cam.height };
    }
    if (s.stateVersion !== this.seenState) {
      this.addNew(nowMs, dpr, Math.max(1, s.stateVersion - this.seenState));
      this.seenState = s.stateVersion;
    }
  }

  private stroke(paths: Record<Link, Path2D>, alpha = 1): void {
    const ctx = this.ctx;
    ctx.globalAlpha = alpha;
    ctx.lineWidth = 1.5;
    for (const l of LINKS) {
      ctx.strokeStyle = this.colours[l];
      ctx.stroke(paths[l]);
    }
    ctx.globalAlpha = 1;
  }

  private segment(p: Path2D, i: number, k: number): void {
    const a = this.store.trailPoint(i, k + 1);
    const b = this.store.trailPoint(i, k);
    if (!a || !b) return;
    const cam = this.camera;
    p.moveTo(cam.sx(a[0]), cam.sy(a[1]));
    p.lineTo(cam.sx(b[0]), cam.sy(b[1]));
  }

  /** Every ring again, each segment as faded as its age (a zoom, a resize, the first draw). */
  private restroke(nowMs: number, dpr: number): void {
    const s = this.store;
    const ctx = this.ctx;
    this.residual = [0, 0];
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    for (let k = TRAIL - 2; k >= 0; k--) {
      const paths: Record<Link, Path2D> = { active: new Path2D(), stale: new Path2D(), lost: new Path2D() };
      for (let i = 0; i < s.ids.length; i++) this.segment(paths[s.link(i, nowMs)], i, k);
      this.stroke(paths, (1 - FADE) ** k);
    }
    for (let i = 0; i < s.ids.length; i++) this.drawn[i] = s.count[i];
    this.seenState = s.stateVersion;
  }

  /** Fade once per frame since the last update, then stroke each UAV's new segments. */
  private addNew(nowMs: number, dpr: number, frames: number): void {
    const s = this.store;
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.globalCompositeOperation = "destination-out";
    ctx.fillStyle = `rgba(0,0,0,${1 - (1 - FADE) ** frames})`;
    ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.globalCompositeOperation = "source-over";
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const paths: Record<Link, Path2D> = { active: new Path2D(), stale: new Path2D(), lost: new Path2D() };
    for (let i = 0; i < s.ids.length; i++) {
      const fresh = Math.min(s.count[i] - this.drawn[i], TRAIL - 1);
      if (fresh <= 0) continue;
      const p = paths[s.link(i, nowMs)];
      for (let k = fresh - 1; k >= 0; k--) this.segment(p, i, k);
      this.drawn[i] = s.count[i];
    }
    this.stroke(paths);
  }

  /** Move the pixels by whole pixels (no resampling blur); the remainder waits for the next shift. */
  private shift(dxPx: number, dyPx: number): void {
    const a = this.canvas;
    const b = this.spare;
    if (b.width !== a.width || b.height !== a.height) {
      b.width = a.width;
      b.height = a.height;
    }
    const bctx = b.getContext("2d")!;
    bctx.clearRect(0, 0, b.width, b.height);
    bctx.drawImage(a, 0, 0);
    const tx = dxPx + this.residual[0];
    const ty = dyPx + this.residual[1];
    const rx = Math.round(tx);
    const ry = Math.round(ty);
    this.residual = [tx - rx, ty - ry];
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, a.width, a.height);
    ctx.drawImage(b, rx, ry);
  }
}
