/**
 * The Replay of a stored mission, clearly labelled REPLAY: a time slider, play / pause, speed
 * 0.25–50×, a jump to any event with a time; the same map, charts and table as live (they read
 * the same store). Seeking is instant: the frames of the whole stored span are held
 * (replay.ts), and a seek rebuilds the store from them — the chart history up to the instant
 * (at most SEEK_ROWS rows), the trail (the last TRAIL frames) and the events up to it. The plan
 * (graph, circle, target, formation) is the mission's and is never touched by a seek.
 *
 * While replaying, the page ignores the live feed of this mission (main.ts); leaving the
 * replay reopens the mission live.
 */
import type { Api, MissionEvent } from "./api";
import { el, setText } from "./dom";
import { loadReplay, type Plan, ReplayData, SPEEDS } from "./replay";
import { type Store, TRAIL } from "./store";

const SEEK_ROWS = 2000;

export class ReplayBar {
  readonly root: HTMLElement;
  active = false;
  private data = new ReplayData();
  private events: MissionEvent[] = [];
  private t = 0;
  private k = -1;
  private playing = false;
  private speed = 1;
  private lastTick = NaN;
  private slider: HTMLInputElement;
  private play: HTMLButtonElement;
  private clock: HTMLElement;
  private speedSel: HTMLSelectElement;
  private jump: HTMLSelectElement;
  private note: HTMLElement;
  onExit: () => void = () => undefined;
  /** Called after every seek (the charts redraw at once, not at their next turn). */
  onSeek: () => void = () => undefined;

  constructor(
    private readonly store: Store,
    private readonly api: Api,
    private readonly plan: () => Plan | null,
  ) {
    this.slider = el("input", { type: "range", min: "0", max: "0", step: "1", value: "0", "aria-label": "Replay time" });
    this.play = el("button", { type: "button", text: "Play" });
    this.clock = el("span", { class: "replay-clock", text: "t = –" });
    this.speedSel = el("select", { "aria-label": "Replay speed" });
    for (const s of SPEEDS) this.speedSel.append(el("option", { value: String(s), text: `${s}×` }));
    this.speedSel.value = "1";
    this.jump = el("select", { "aria-label": "Jump to event" });
    this.note = el("span", { class: "muted" });
    const exit = el("button", { type: "button", text: "Exit replay" });
    this.root = el(
      "div",
      { class: "replaybar", role: "toolbar", "aria-label": "Replay", hidden: "" },
      el("strong", { class: "replay-badge", text: "REPLAY" }),
      this.play,
      this.slider,
      this.clock,
      el("label", {}, "Speed ", this.speedSel),
      el("label", {}, "Jump to ", this.jump),
      this.note,
      exit,
    );
    this.slider.addEventListener("input", () => {
      this.pause();
      this.seek(this.data.t[Number(this.slider.value)] ?? 0);
    });
    this.play.addEventListener("click", () => (this.playing ? this.pause() : this.resume()));
    this.speedSel.addEventListener("change", () => (this.speed = Number(this.speedSel.value)));
    this.jump.addEventListener("change", () => {
      const t = Number(this.jump.value);
      if (this.jump.value !== "" && Number.isFinite(t)) {
        this.pause();
        this.seek(t);
      }
      this.jump.value = "";
    });
    exit.addEventListener("click", () => this.exit());
  }

  /** Load mission `id`'s stored span and its events, and show its first instant. */
  async enter(id: string): Promise<void> {
    this.active = true;
    this.root.hidden = false;
    document.body.classList.add("replaying");
    this.pause();
    setText(this.note, "loading the stored frames…");
    try {
      const [data, ev] = await Promise.all([loadReplay(this.api, id), this.api.events(id, 10_000)]);
      if (!this.active) return;
      this.data = data;
      this.events = ev.events.filter((e) => Number.isFinite(e.t_s));
    } catch (e) {
      setText(this.note, `cannot replay: ${e instanceof Error ? e.message : String(e)}`);
      return;
    }
    const n = this.data.length;
    this.slider.max = String(Math.max(0, n - 1));
    this.jump.replaceChildren(
      el("option", { value: "", text: `${this.events.length} events…` }),
      ...this.events.map((e) => el("option", { value: String(e.t_s), text: `t = ${e.t_s.toFixed(1)} s  ${e.type}${uavOf(e)}` })),
    );
    setText(this.note, n ? `${n} frames every ${this.data.step.toFixed(1)} s` : "nothing stored for this mission");
    if (n) this.seek(this.data.t[0]);
  }

  exit(): void {
    if (!this.active) return;
    this.active = false;
    this.pause();
    this.root.hidden = true;
    document.body.classList.remove("replaying");
    this.store.replayAt = null;
    this.onExit();
  }

  private pause(): void {
    this.playing = false;
    setText(this.play, "Play");
  }

  private resume(): void {
    if (this.data.length === 0) return;
    if (this.k >= this.data.length - 1) this.seek(this.data.t[0]);
    this.playing = true;
    this.lastTick = NaN;
    setText(this.play, "Pause");
  }

  /** Show mission time `t` at once: rebuild the store from the frames (module docstring). */
  seek(t: number): void {
    const plan = this.plan();
    const k = this.data.index(t);
    if (k < 0 || !plan) return;
    const at = Math.max(this.data.t[0], Math.min(t, this.data.t[this.data.length - 1]));
    const s = this.store;
    s.reset();
    s.replayAt = at;
    const lastFull = Math.max(0, k - TRAIL + 1);
    const stride = Math.max(1, Math.ceil(lastFull / SEEK_ROWS));
    for (let j = 0; j < lastFull; j += stride) this.apply(j, plan);
    for (let j = lastFull; j <= k; j++) this.apply(j, plan);
    for (const e of this.events) if (e.t_s <= at) s.applyEvent(e);
    this.k = k;
    this.t = at;
    this.show();
    this.onSeek();
  }

  private apply(k: number, plan: Plan): void {
    this.store.applyState(this.data.columnsAt(k));
    this.store.applyMetrics(this.data.metricsAt(k, plan));
  }

  /** One render-loop step: advance the replayed time while playing. */
  tick(nowMs: number): void {
    if (!this.active || !this.playing) return;
    const dt = Number.isFinite(this.lastTick) ? (nowMs - this.lastTick) / 1000 : 0;
    this.lastTick = nowMs;
    const plan = this.plan();
    if (!plan) return;
    const before = this.t;
    this.t = Math.min(this.data.t[this.data.length - 1], this.t + dt * this.speed);
    const k = this.data.index(this.t);
    if (k - this.k > 200) this.seek(this.t); // far ahead (high speed, slow page): rebuild at once
    else if (k > this.k) {
      for (let j = this.k + 1; j <= k; j++) this.apply(j, plan);
      this.k = k;
    }
    for (const e of this.events) if (e.t_s > before && e.t_s <= this.t) this.store.applyEvent(e);
    this.store.replayAt = this.t;
    if (this.k >= this.data.length - 1) this.pause();
    this.show();
  }

  private show(): void {
    this.slider.value = String(Math.max(0, this.k));
    const end = this.data.t[this.data.length - 1];
    setText(this.clock, `t = ${this.t.toFixed(1)} s of ${Number.isFinite(end) ? end.toFixed(1) : "–"} s`);
  }
}

function uavOf(e: MissionEvent): string {
  const u = e.detail?.uav_id;
  return typeof u === "string" ? ` ${u}` : "";
}
