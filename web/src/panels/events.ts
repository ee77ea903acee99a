/**
 * Events and alerts: the active alerts pinned on top until cleared; the history below,
 * newest first, filterable by type prefix; a click on an event or alert that names a UAV
 * centres the map on it. Re-rendered when the store's event version changes (batched by the
 * render loop), at most the newest 300 history rows in the DOM.
 */
import type { MissionEvent } from "../api";
import { el, setText } from "../dom";
import type { Store } from "../store";

const SHOWN = 300;

function uavOf(d: Record<string, unknown>): string | null {
  if (typeof d.uav_id === "string") return d.uav_id;
  if (Array.isArray(d.uav_ids) && typeof d.uav_ids[0] === "string") return d.uav_ids[0];
  return null;
}

function describe(e: MissionEvent): string {
  const d = e.detail ?? {};
  const parts: string[] = [];
  for (const k of ["kind", "uav_id", "uav_ids", "reason", "detail", "link"]) {
    const v = d[k];
    if (v === undefined || v === null || v === "") continue;
    parts.push(Array.isArray(v) ? v.join(", ") : typeof v === "object" ? JSON.stringify(v) : String(v));
  }
  return parts.join(" — ");
}

export class EventsPanel {
  readonly root: HTMLElement;
  private pinned: HTMLElement;
  private list: HTMLElement;
  private type: HTMLSelectElement;
  private seen = -1;
  private count: HTMLElement;
  onFocusUav: (id: string) => void = () => undefined;

  constructor(private readonly store: Store) {
    this.pinned = el("ul", { class: "alerts", "aria-label": "Active alerts" });
    this.list = el("ul", { class: "events", "aria-label": "Event history" });
    this.type = el("select", { "aria-label": "Event type" });
    for (const [v, label] of [["", "all types"], ["alert.", "alerts"], ["uav.", "UAV link and membership"], ["mission.", "mission lifecycle"], ["audit.", "audit"]]) {
      this.type.append(el("option", { value: v, text: label }));
    }
    this.type.addEventListener("change", () => this.render(true));
    this.count = el("span", { class: "muted" });
    this.root = el(
      "section",
      { class: "events-panel", "aria-label": "Events and alerts" },
      el("h3", { text: "Active alerts" }),
      this.pinned,
      el("div", { class: "row" }, el("h3", { text: "History" }), this.type, this.count),
      this.list,
    );
  }

  private item(text: string, cls: string, uav: string | null): HTMLElement {
    const li = el("li", { class: cls });
    if (uav) {
      const b = el("button", { type: "button", class: "linkish", text, title: `centre the map on ${uav}` });
      b.addEventListener("click", () => this.onFocusUav(uav));
      li.append(b);
    } else li.textContent = text;
    return li;
  }

  render(force = false): void {
    const s = this.store;
    if (!force && s.eventsVersion === this.seen) return;
    this.seen = s.eventsVersion;
    const alerts = [...s.alerts.values()].sort((a, b) => a.raised_at_s - b.raised_at_s);
    this.pinned.replaceChildren(
      ...(alerts.length
        ? alerts.map((a) => this.item(`${a.kind} — ${a.uav_ids.join(", ")} — ${a.detail} (since t = ${a.raised_at_s.toFixed(1)} s)`, `alert kind-${a.kind}`, a.uav_ids[0] ?? null))
        : [el("li", { class: "muted", text: "none" })]),
    );
    const prefix = this.type.value;
    const out: HTMLElement[] = [];
    for (let i = s.events.length - 1; i >= 0 && out.length < SHOWN; i--) {
      const e = s.events[i];
      if (prefix && !e.type.startsWith(prefix)) continue;
      const t = Number.isFinite(e.t_s) ? `t = ${e.t_s.toFixed(1)} s` : "";
      out.push(this.item(`${t}  ${e.type}  ${describe(e)}`, `ev ${e.type.split(".")[0]}`, uavOf(e.detail ?? {})));
    }
    this.list.replaceChildren(...out);
    setText(this.count, `${s.events.length} events`);
  }
}
