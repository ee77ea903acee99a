/**
 * The tactical map (canvas, local ENU metres, no tiles): target (the circle's centre from the
 * UAVs' ranges and bearings; and, once the target publishes, its *measured* track and state:
 * an orange diamond with its velocity and its offset from the spec's nominal track), the r_d circle, the
 * information-architecture edges (arrow j → i when UAV i listens to UAV j, from the mission's
 * graph), each UAV as a heading glyph with its id and a fading trail, coloured by link with the
 * word beside any UAV that is not active and a dashed ring when degraded; scale bar; cursor
 * readout. Pan (drag, arrow keys), zoom (wheel, + / -), fit (F), follow target (T): the target
 * centred and, zooming out when it must, the r_d circle and every UAV not lost inside the canvas
 * (centring alone could leave the formation off a smaller map, e.g. from 1920x1080 to 1280x720).
 * Panning, or zooming in past the formation, stops following (as the operator then wants that view).
 *
 * Trails are their own incremental layer (trails.ts). `draw()` is called by the render loop
 * every animation frame; it reads the store and redraws only when something changed.
 */
import type { Link } from "./api";
import { Camera, formatMetres, niceLength } from "./view";
import type { Store } from "./store";
import { TrailLayer } from "./trails";
import { type Box, LABEL_H, type Label, labelWords, placeLabels } from "./labels";

export { placeLabels } from "./labels";

export const LINK_COLOUR: Record<Link, string> = { active: "#2f9e55", stale: "#d98a00", lost: "#d0453a" };

export class MapView {
  readonly camera = new Camera();
  follow = true;
  radius_m = 0;
  /** [listener, source] pairs of the graph (i listens to j). */
  edges: [string, string][] = [];
  selected = new Set<string>();
  /** The spec's target at t = 0 (m, ENU), drawn until a UAV's range and bearing place it. */
  plannedTarget: { x: number; y: number } | null = null;
  /** What the map says while it has no UAV. */
  emptyText = "no mission open";
  private trails: TrailLayer;
  private ctx: CanvasRenderingContext2D;
  private cursor: { x: number; y: number } | null = null;
  private dragging: { x: number; y: number } | null = null;
  private dpr = 1;
  private fittedOnce = false;
  private drawnKey = "";
  private drawnMs = -Infinity;
  /** The boxes the map's own words hold in this draw (target, r_d, measured target): no UAV label goes there. */
  private reserved: Box[] = [];

  constructor(
    private readonly canvas: HTMLCanvasElement,
    private readonly store: Store,
    private readonly readout: HTMLElement,
  ) {
    this.ctx = canvas.getContext("2d")!;
    // The trail layer is its own canvas under the map (the browser composites the two), so a
    // redraw of the glyphs never copies the trails.
    const layer = document.createElement("canvas");
    layer.className = "trails";
    layer.setAttribute("aria-hidden", "true");
    canvas.before(layer);
    this.trails = new TrailLayer(layer, store, this.camera, LINK_COLOUR);
    this.bind();
  }

  private bind(): void {
    const c = this.canvas;
    c.addEventListener("pointerdown", (e) => {
      this.dragging = { x: e.clientX, y: e.clientY };
      c.setPointerCapture(e.pointerId);
    });
    c.addEventListener("pointerup", (e) => {
      this.dragging = null;
      c.releasePointerCapture(e.pointerId);
    });
    c.addEventListener("pointermove", (e) => {
      const r = c.getBoundingClientRect();
      this.cursor = { x: e.clientX - r.left, y: e.clientY - r.top };
      if (this.dragging) {
        this.follow = false;
        this.camera.panPx(e.clientX - this.dragging.x, e.clientY - this.dragging.y);
        this.dragging = { x: e.clientX, y: e.clientY };
      }
      this.updateReadout();
    });
    c.addEventListener("pointerleave", () => {
      this.cursor = null;
      this.updateReadout();
    });
    c.addEventListener(
      "wheel",
      (e) => {
        e.preventDefault();
        const r = c.getBoundingClientRect();
        this.zoom(Math.exp(-e.deltaY * 0.0015), e.clientX - r.left, e.clientY - r.top);
      },
      { passive: false },
    );
    c.addEventListener("keydown", (e) => {
      const step = 60;
      const keys: Record<string, () => void> = {
        ArrowLeft: () => this.pan(step, 0),
        ArrowRight: () => this.pan(-step, 0),
        ArrowUp: () => this.pan(0, step),
        ArrowDown: () => this.pan(0, -step),
        "+": () => this.zoom(1.25),
        "=": () => this.zoom(1.25),
        "-": () => this.zoom(0.8),
        f: () => this.fit(),
        t: () => (this.follow = !this.follow),
      };
      const k = keys[e.key];
      if (k) {
        e.preventDefault();
        k();
      }
    });
  }

  /** Zoom by `factor` about canvas pixel (px, py); zooming in so far that the formation no longer fits
   * the canvas stops following the target (following would zoom straight back out). */
  zoom(factor: number, px?: number, py?: number): void {
    this.camera.zoomAt(factor, px, py);
    const t = this.store.target ?? this.plannedTarget;
    // judged as following draws it: centred on the target (the planned one until it is estimated)
    if (factor > 1 && this.follow && t && this.camera.fitScale(this.formationPoints(t, performance.now()), 24, t.x, t.y) < this.camera.scale)
      this.follow = false;
  }

  private pan(dx: number, dy: number): void {
    this.follow = false;
    this.camera.panPx(dx, dy);
  }

  private updateReadout(): void {
    if (!this.cursor) {
      this.readout.textContent = "cursor: off the map";
      return;
    }
    const x = this.camera.wx(this.cursor.x);
    const y = this.camera.wy(this.cursor.y);
    this.readout.textContent = `cursor: x ${x.toFixed(0)} m east, y ${y.toFixed(0)} m north (ENU)`;
  }

  /** Centre the map on a UAV (stops following the target). */
  centreOn(uavId: string): boolean {
    const i = this.store.index.get(uavId);
    if (i === undefined || !Number.isFinite(this.store.x[i])) return false;
    this.follow = false;
    this.camera.centre(this.store.x[i], this.store.y[i]);
    return true;
  }

  /** Show every UAV and the r_d circle. */
  fit(): void {
    const s = this.store;
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    const add = (x: number, y: number) => {
      if (!Number.isFinite(x) || !Number.isFinite(y)) return;
      x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
    };
    for (let i = 0; i < s.ids.length; i++) add(s.x[i], s.y[i]);
    const t = s.target ?? this.plannedTarget;
    if (t) {
      add(t.x - this.radius_m, t.y - this.radius_m);
      add(t.x + this.radius_m, t.y + this.radius_m);
    }
    // A quarter more on each side: the UAVs keep moving after the fit.
    const mx = (x1 - x0) * 0.25;
    const my = (y1 - y0) * 0.25;
    if (x0 <= x1) this.camera.fit(x0 - mx, y0 - my, x1 + mx, y1 + my);
  }

  /** The points "follow target" keeps on the canvas (m): the r_d circle's extremes, every UAV not lost. */
  private formationPoints(t: { x: number; y: number }, nowMs: number): number[] {
    const s = this.store;
    const r = this.radius_m;
    const xy = r > 0 ? [t.x - r, t.y, t.x + r, t.y, t.x, t.y - r, t.x, t.y + r] : [];
    for (let i = 0; i < s.ids.length; i++) if (s.link(i, nowMs) !== "lost") xy.push(s.x[i], s.y[i]);
    return xy;
  }

  private resize(): boolean {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth));
    const h = Math.max(1, Math.round(this.canvas.clientHeight));
    if (this.canvas.width !== Math.round(w * dpr) || this.canvas.height !== Math.round(h * dpr) || dpr !== this.dpr) {
      this.dpr = dpr;
      this.canvas.width = this.trails.canvas.width = Math.round(w * dpr);
      this.canvas.height = this.trails.canvas.height = Math.round(h * dpr);
      this.camera.resize(w, h);
      return true;
    }
    return false;
  }

  /** Redraw when the data, the view or the selection changed, and at least every 250 ms (links age);
   * true when it drew (the render loop then leaves the panels and charts to the next frames). */
  draw(nowMs: number): boolean {
    const s = this.store;
    const resized = this.resize();
    const key = `${s.stateVersion}:${s.fleetVersion}:${this.camera.version}:${this.edges.length}:${[...this.selected].join()}:${this.follow}:${this.radius_m}`;
    if (!resized && key === this.drawnKey && nowMs - this.drawnMs < 250) return false;
    this.drawnKey = key;
    this.drawnMs = nowMs;
    // Before mission time 0 no UAV tracks yet, so there is no target estimate (range and bearing are
    // null): fit and follow the planned target until there is one, or the UAVs loitering 400-700 m
    // out stay off a map fitted to the planned circle (screenshot 04b, 2026-12-18).
    const ref = s.target ?? this.plannedTarget;
    if (!this.fittedOnce && s.ids.length > 0 && ref) {
      this.fit();
      this.fittedOnce = true;
    }
    if (!this.fittedOnce && s.ids.length === 0 && this.plannedTarget && this.radius_m > 0 && this.camera.width > 1) {
      const p = this.plannedTarget;
      this.camera.fit(p.x - this.radius_m * 1.5, p.y - this.radius_m * 1.5, p.x + this.radius_m * 1.5, p.y + this.radius_m * 1.5);
    }
    if (this.follow && ref) {
      // Follow with a one-pixel dead band: the target estimate's jitter must not move the view.
      const c = this.camera;
      if (Math.abs(ref.x - c.cx) * c.scale >= 1 || Math.abs(ref.y - c.cy) * c.scale >= 1) c.centre(ref.x, ref.y);
      c.include(this.formationPoints(ref, nowMs));
    }
    const cam = this.camera;
    this.trails.update(nowMs, this.dpr);
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height); // transparent: the trail layer is below
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    this.reserved = [];
    this.drawGrid();
    if (ref) this.drawTarget(ref.x, ref.y);
    this.drawMeasured();
    this.drawEdges();
    this.drawScaleBar(); // before the UAVs: its words are reserved, no UAV label goes over them
    this.drawUavs(nowMs);
    if (s.ids.length === 0) {
      ctx.fillStyle = "#b8c7d6";
      ctx.font = "14px system-ui, sans-serif";
      ctx.textAlign = "center";
      ctx.fillText(this.emptyText, cam.width / 2, 40);
      ctx.textAlign = "start";
    }
    return true;
  }

  private drawGrid(): void {
    const ctx = this.ctx;
    const cam = this.camera;
    const step = niceLength(cam.scale, 160);
    ctx.strokeStyle = "#1c2a38";
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let x = Math.floor(cam.wx(0) / step) * step; x <= cam.wx(cam.width); x += step) {
      ctx.moveTo(Math.round(cam.sx(x)) + 0.5, 0);
      ctx.lineTo(Math.round(cam.sx(x)) + 0.5, cam.height);
    }
    for (let y = Math.floor(cam.wy(cam.height) / step) * step; y <= cam.wy(0); y += step) {
      ctx.moveTo(0, Math.round(cam.sy(y)) + 0.5);
      ctx.lineTo(cam.width, Math.round(cam.sy(y)) + 0.5);
    }
    ctx.stroke();
  }

  private drawTarget(x: number, y: number): void {
    const ctx = this.ctx;
    const cam = this.camera;
    const px = cam.sx(x);
    const py = cam.sy(y);
    if (this.radius_m > 0) {
      ctx.strokeStyle = "#5b7fa6";
      ctx.setLineDash([6, 6]);
      ctx.lineWidth = 1.25;
      ctx.beginPath();
      ctx.arc(px, py, this.radius_m * cam.scale, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.fillStyle = "#8fb0d6";
      ctx.font = "12px system-ui, sans-serif";
      this.word(`r_d ${formatMetres(this.radius_m)}`, px + this.radius_m * cam.scale * 0.71 + 4, py - this.radius_m * cam.scale * 0.71);
    }
    ctx.strokeStyle = "#f2f2f2";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(px - 8, py); ctx.lineTo(px + 8, py); ctx.moveTo(px, py - 8); ctx.lineTo(px, py + 8);
    ctx.stroke();
    ctx.beginPath();
    ctx.arc(px, py, 4, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.fillStyle = "#f2f2f2";
    this.word("target", px + 8, py + 16);
  }

  /** One of the map's own words, in the current fill style; its box is kept clear of UAV labels. */
  private word(text: string, x: number, y: number): void {
    this.ctx.fillText(text, x, y);
    this.reserved.push([x - 2, y - LABEL_H + 2, this.ctx.measureText(text).width + 4, LABEL_H + 2]);
  }

  private drawMeasured(): void {
    const m = this.store.measured;
    if (!m) return;
    const ctx = this.ctx;
    const cam = this.camera;
    const track = this.store.measuredTrack;
    ctx.strokeStyle = "rgba(255, 159, 67, 0.7)";
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    track.forEach(([x, y], k) => (k ? ctx.lineTo(cam.sx(x), cam.sy(y)) : ctx.moveTo(cam.sx(x), cam.sy(y))));
    ctx.stroke();
    const px = cam.sx(m.x);
    const py = cam.sy(m.y);
    ctx.fillStyle = "#ff9f43";
    ctx.beginPath();
    ctx.moveTo(px, py - 7); ctx.lineTo(px + 7, py); ctx.lineTo(px, py + 7); ctx.lineTo(px - 7, py);
    ctx.closePath();
    ctx.fill();
    if (Number.isFinite(m.vx) && Number.isFinite(m.vy)) {
      ctx.strokeStyle = "#ff9f43";
      ctx.beginPath();
      ctx.moveTo(px, py);
      ctx.lineTo(px + m.vx * 10 * cam.scale, py - m.vy * 10 * cam.scale); // 10 s ahead
      ctx.stroke();
    }
    ctx.font = "12px system-ui, sans-serif";
    const off = Number.isFinite(m.offset_m) ? `, ${formatMetres(m.offset_m)} off nominal` : "";
    this.word(`${m.target_id} measured${off}`, px + 9, py - 8);
    this.canvas.dataset.measuredTarget = `${m.x.toFixed(1)} ${m.y.toFixed(1)}`; // what is drawn, for tests and tools
  }

  private drawEdges(): void {
    if (this.edges.length === 0 || this.edges.length > 4000) return;
    const s = this.store;
    const cam = this.camera;
    const ctx = this.ctx;
    const lines = new Path2D();
    const heads = new Path2D();
    for (const [listener, source] of this.edges) {
      const i = s.index.get(listener);
      const j = s.index.get(source);
      if (i === undefined || j === undefined) continue;
      let ax = cam.sx(s.x[j]), ay = cam.sy(s.y[j]), bx = cam.sx(s.x[i]), by = cam.sy(s.y[i]);
      const len = Math.hypot(bx - ax, by - ay);
      if (!(len > 24)) continue;
      const ux = (bx - ax) / len, uy = (by - ay) / len;
      // Offset to the right of the direction so i→j and j→i are both visible.
      ax += -uy * 3 + ux * 12; ay += ux * 3 + uy * 12; bx += -uy * 3 - ux * 12; by += ux * 3 - uy * 12;
      lines.moveTo(ax, ay);
      lines.lineTo(bx, by);
      heads.moveTo(bx, by);
      heads.lineTo(bx - ux * 8 - uy * 4, by - uy * 8 + ux * 4);
      heads.lineTo(bx - ux * 8 + uy * 4, by - uy * 8 - ux * 4); // fill() closes it: no closePath (drawUavs)
    }
    ctx.strokeStyle = "rgba(160, 190, 230, 0.55)";
    ctx.fillStyle = "rgba(160, 190, 230, 0.8)";
    ctx.lineWidth = 1;
    ctx.stroke(lines);
    ctx.fill(heads);
  }

  private drawUavs(nowMs: number): void {
    const s = this.store;
    const cam = this.camera;
    const ctx = this.ctx;
    const n = s.ids.length;
    const size = n > 200 ? 5 : 8;
    const paths: Record<Link, Path2D> = { active: new Path2D(), stale: new Path2D(), lost: new Path2D() };
    const degraded = new Path2D();
    const labels: Label[] = [];
    let off = 0; // UAVs not lost whose glyph is off the canvas
    for (let i = 0; i < n; i++) {
      if (!Number.isFinite(s.x[i])) continue;
      const px = cam.sx(s.x[i]);
      const py = cam.sy(s.y[i]);
      const link = s.link(i, nowMs);
      if (px < 0 || py < 0 || px > cam.width || py > cam.height) off += link === "lost" ? 0 : 1;
      if (px < -20 || py < -20 || px > cam.width + 20 || py > cam.height + 20) continue;
      const h = -s.heading[i]; // screen y is down: a CCW world angle is CW on screen
      const c = Math.cos(h), sn = Math.sin(h);
      const p = paths[link];
      p.moveTo(px + c * size * 1.6, py + sn * size * 1.6);
      p.lineTo(px - c * size + sn * size * 0.8, py - sn * size - c * size * 0.8);
      p.lineTo(px - c * size * 0.4, py - sn * size * 0.4);
      // fill() closes every subpath itself; an explicit closePath() per glyph doubled the cost of
      // filling 1000 glyphs in Chromium's software canvas (2.5 vs 5.5 ms, 2026-12-17).
      p.lineTo(px - c * size - sn * size * 0.8, py - sn * size + c * size * 0.8);
      if (s.degraded[i]) {
        degraded.moveTo(px + size * 2.2, py);
        degraded.arc(px, py, size * 2.2, 0, 2 * Math.PI);
      }
      labels.push([px, py, s.ids[i], link, s.degraded[i] === 1]);
    }
    for (const l of ["active", "stale", "lost"] as Link[]) {
      ctx.fillStyle = LINK_COLOUR[l];
      ctx.globalAlpha = l === "active" ? 1 : 0.75;
      ctx.fill(paths[l]);
    }
    ctx.globalAlpha = 1;
    this.canvas.dataset.uavsOffMap = String(off); // for tests and tools, as data-measured-target
    ctx.strokeStyle = "#ffd54a";
    ctx.setLineDash([3, 3]);
    ctx.lineWidth = 1.5;
    ctx.stroke(degraded);
    ctx.setLineDash([]);
    ctx.font = "12px system-ui, sans-serif";
    for (const [px, py, id, link, deg, tx, ty] of placeLabels(labels, this.selected, this.reserved, size, undefined, [cam.width, cam.height])) {
      ctx.fillStyle = link === "active" ? "#d7e3f0" : LINK_COLOUR[link];
      ctx.fillText(labelWords(id, link, deg), tx, ty);
      if (this.selected.has(id)) {
        ctx.strokeStyle = "#ffffff";
        ctx.lineWidth = 1;
        ctx.beginPath();
        ctx.arc(px, py, size * 2.8, 0, 2 * Math.PI);
        ctx.stroke();
      }
    }
  }

  private drawScaleBar(): void {
    const ctx = this.ctx;
    const cam = this.camera;
    const m = niceLength(cam.scale);
    const px = m * cam.scale;
    const x0 = 16;
    const y0 = cam.height - 18;
    ctx.strokeStyle = "#e8eef5";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x0, y0 - 5); ctx.lineTo(x0, y0); ctx.lineTo(x0 + px, y0); ctx.lineTo(x0 + px, y0 - 5);
    ctx.stroke();
    ctx.fillStyle = "#e8eef5";
    ctx.font = "12px system-ui, sans-serif";
    this.word(formatMetres(m), x0 + px + 6, y0);
    this.word("N ↑  ENU, metres", cam.width - 118, 18);
  }
}
