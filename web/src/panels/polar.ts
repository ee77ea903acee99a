/**
 * Phase-gap polar plot (issue 14): the UAVs at their bearings round the target (unit circle, CCW
 * from +x = east, as the map), in slot order, each gap between slot-neighbours drawn as an arc
 * coloured by its error against θ_d — green within 1°, amber within 10°, red beyond — and labelled
 * with the error (deg). Ring: every gap, θ_d = 2π/n; chain: the gap ahead of each follower, θ_d
 * the mission's. Bearings from the store's positions and the target estimate (ENU m).
 */
import { el } from "../dom";
import type { Store } from "../store";

const TWO_PI = 2 * Math.PI;
const wrapPi = (a: number): number => a - TWO_PI * Math.floor((a + Math.PI) / TWO_PI);

export function gapColour(errDeg: number): string {
  const e = Math.abs(errDeg);
  return e < 1 ? "#4caf50" : e < 10 ? "#ffb020" : "#ef5350";
}

export class PolarPlot {
  readonly canvas = el("canvas", { class: "polar", width: "320", height: "320", "aria-label": "Phase gaps round the target" });
  readonly root = el("figure", { class: "polar-plot" }, this.canvas, el("figcaption", { text: "phase gaps: each arc coloured by its error against θ_d (green < 1°, amber < 10°, red)" }));
  private seen = -1;

  draw(store: Store, architecture: string, spacingRad: number): void {
    if (store.stateVersion === this.seen) return;
    this.seen = store.stateVersion;
    const ctx = this.canvas.getContext("2d");
    const t = store.target;
    if (!ctx) return;
    const w = this.canvas.width;
    const c = w / 2;
    const R = w * 0.38;
    ctx.clearRect(0, 0, w, w);
    ctx.strokeStyle = "#3a4a5a";
    ctx.beginPath();
    ctx.arc(c, c, R, 0, TWO_PI);
    ctx.stroke();
    if (!t) return;
    const slots: { id: string; slot: number; b: number }[] = [];
    for (let i = 0; i < store.ids.length; i++) {
      if (Number.isFinite(store.slot[i]) && Number.isFinite(store.x[i])) slots.push({ id: store.ids[i], slot: store.slot[i], b: Math.atan2(store.y[i] - t.y, store.x[i] - t.x) });
    }
    slots.sort((a, b) => a.slot - b.slot);
    const n = slots.length;
    const thetaD = architecture === "ring" ? TWO_PI / Math.max(1, n) : spacingRad;
    const px = (b: number, r = R): [number, number] => [c + r * Math.cos(b), c - r * Math.sin(b)];
    ctx.lineWidth = 5;
    ctx.font = "11px system-ui, sans-serif";
    for (let k = 0; k < n; k++) {
      const next = slots[k + 1] ?? (architecture === "ring" && n > 1 ? slots[0] : undefined);
      if (!next) continue;
      const gap = ((next.b - slots[k].b) % TWO_PI + TWO_PI) % TWO_PI;
      const err = (wrapPi(gap - thetaD) * 180) / Math.PI;
      ctx.strokeStyle = gapColour(err);
      ctx.beginPath();
      ctx.arc(c, c, R, -slots[k].b - gap, -slots[k].b); // canvas angles run clockwise
      ctx.stroke();
      if (n <= 24) {
        const [lx, ly] = px(slots[k].b + gap / 2, R + 18);
        ctx.fillStyle = gapColour(err);
        ctx.fillText(`${err >= 0 ? "+" : ""}${err.toFixed(1)}°`, lx - 14, ly + 4);
      }
    }
    ctx.fillStyle = "#e0e6ee";
    for (const s of slots) {
      const [x, y] = px(s.b);
      ctx.beginPath();
      ctx.arc(x, y, 4, 0, TWO_PI);
      ctx.fill();
      if (n <= 24) ctx.fillText(s.id, x + 6, y - 6);
    }
    this.canvas.dataset.gaps = String(architecture === "ring" ? n : Math.max(0, n - 1));
  }
}
