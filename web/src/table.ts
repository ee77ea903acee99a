/**
 * The fleet table: sortable (header buttons, aria-sort), filterable, virtualised (virtual.ts),
 * with summary chips counting UAVs by link and by alert, a selection and the per-UAV commands
 * hold / resume / return / release behind a confirmation that names the UAVs, then each UAV's
 * result. Refreshed a few times a second by the render loop (`refresh`), not per frame.
 */
import type { Api, Link, Mission, UavOp } from "./api";
import { ApiError } from "./api";
import { el, fmt, guard, setText } from "./dom";
import { filterRows, fleetRows, sortRows, type FleetRow, type SortKey, type SortSpec } from "./fleetrows";
import type { Store } from "./store";
import { previewElement, previewView } from "./releasepreview";
import { rowWindow } from "./virtual";

const ROW_PX = 26;
const COLUMNS: [SortKey, string][] = [
  ["id", "UAV"],
  ["slot", "slot"],
  ["neighbours", "listens to"],
  ["mode", "mode"],
  ["link", "link (age)"],
  ["radius_error_m", "r − r_d (m)"],
  ["spacing_error_deg", "spacing error (°)"],
  ["airspeed_mps", "airspeed (m/s)"],
  ["alerts", "alerts"],
];
const OPS: UavOp[] = ["hold", "resume", "return", "release"];

export class FleetTable {
  readonly root: HTMLElement;
  private body: HTMLElement;
  private spacer: HTMLElement;
  private rowsEl: HTMLElement;
  private chips: HTMLElement;
  private filter: HTMLInputElement;
  private results: HTMLElement;
  private opButtons: HTMLButtonElement[] = [];
  private headerButtons = new Map<SortKey, HTMLButtonElement>();
  private sort: SortSpec = { key: "slot", dir: 1 };
  private rows: FleetRow[] = [];
  private pool: HTMLElement[] = [];
  readonly selected = new Set<string>();
  private commandReason = "sign in";
  onSelect: (ids: Set<string>) => void = () => undefined;
  onFocusUav: (id: string) => void = () => undefined;

  constructor(
    private readonly store: Store,
    private readonly api: Api,
    private readonly confirmDialog: (title: string, lines: (string | Node)[]) => Promise<boolean>,
  ) {
    this.filter = el("input", { type: "search", placeholder: "filter: id, mode, link, alert", "aria-label": "Filter UAVs" });
    this.filter.addEventListener("input", () => this.refresh(null, true));
    this.chips = el("div", { class: "chips", role: "status", "aria-label": "UAVs by link and alert" });
    const ops = el("div", { class: "ops" });
    for (const op of OPS) {
      const b = el("button", { type: "button", text: `${op[0].toUpperCase()}${op.slice(1)} selected` });
      b.addEventListener("click", () => void this.command(op));
      this.opButtons.push(b);
      ops.append(b);
    }
    const clear = el("button", { type: "button", text: "Clear selection" });
    clear.addEventListener("click", () => {
      this.selected.clear();
      this.onSelect(this.selected);
      this.refresh(null, true);
    });
    ops.append(clear);
    this.results = el("div", { class: "results", role: "log", "aria-label": "Command results" });
    const head = el("div", { class: "trow thead", role: "row" });
    head.append(el("span", { class: "tcell sel", role: "columnheader", "aria-label": "selected", text: "✓" }));
    for (const [key, label] of COLUMNS) {
      const b = el("button", { type: "button", class: "sort", text: label });
      b.addEventListener("click", () => {
        this.sort = { key, dir: this.sort.key === key ? (-this.sort.dir as 1 | -1) : 1 };
        this.refresh(null, true);
      });
      this.headerButtons.set(key, b);
      head.append(el("span", { class: `tcell c-${key}`, role: "columnheader" }, b));
    }
    this.rowsEl = el("div", { class: "trows" });
    this.spacer = el("div", { class: "tspacer" }, this.rowsEl);
    this.body = el("div", { class: "tbody", tabindex: "0", "aria-label": "Fleet rows" }, this.spacer);
    this.body.addEventListener("scroll", () => this.renderWindow());
    this.root = el(
      "section",
      { class: "fleet", "aria-label": "Fleet" },
      el("div", { class: "fleet-top" }, this.chips, this.filter),
      ops,
      el("div", { class: "table", role: "table", "aria-label": "Fleet table" }, head, this.body),
      this.results,
    );
  }

  /** Who may command (tooltip of the disabled buttons when not). */
  setCommandReason(reason: string): void {
    this.commandReason = reason;
    this.updateOps();
  }

  private updateOps(): void {
    const none = this.selected.size === 0 ? "select one or more UAVs first" : "";
    for (const b of this.opButtons) guard(b, this.commandReason || none);
  }

  /** Rebuild the rows (sort, filter) and the visible window. */
  refresh(mission: Mission | null | undefined, force = false): void {
    if (mission !== undefined) this.mission = mission;
    const now = performance.now();
    const all = fleetRows(this.store, this.mission, now);
    this.rows = sortRows(filterRows(all, this.filter.value), this.sort);
    const counts: Record<Link, number> = { active: 0, stale: 0, lost: 0 };
    const alerts = new Map<string, number>();
    for (const r of all) {
      counts[r.link] += 1;
      for (const a of r.alerts ? r.alerts.split(", ") : []) alerts.set(a, (alerts.get(a) ?? 0) + 1);
    }
    const chipText = [
      `${all.length} UAVs`,
      ...(["active", "stale", "lost"] as Link[]).map((l) => `${counts[l]} ${l}`),
      ...[...alerts].map(([k, n]) => `${n} ${k} alert${n === 1 ? "" : "s"}`),
    ];
    const chips = chipText.map((t, i) => `<span class="chip ${i >= 1 && i <= 3 ? `link-${["active", "stale", "lost"][i - 1]}` : i > 3 ? "alert" : ""}">${t}</span>`).join("");
    if (this.chips.dataset.v !== chips) {
      this.chips.innerHTML = chips;
      this.chips.dataset.v = chips;
    }
    for (const [key, b] of this.headerButtons) {
      const cell = b.parentElement!;
      cell.setAttribute("aria-sort", key === this.sort.key ? (this.sort.dir === 1 ? "ascending" : "descending") : "none");
    }
    this.updateOps();
    this.renderWindow(force);
  }

  private mission: Mission | null = null;

  private rowEl(): HTMLElement {
    const r = el("div", { class: "trow", role: "row" });
    const cb = el("input", { type: "checkbox" });
    cb.addEventListener("change", () => {
      const id = r.dataset.id!;
      if (cb.checked) this.selected.add(id);
      else this.selected.delete(id);
      this.onSelect(this.selected);
      this.updateOps();
    });
    r.append(el("span", { class: "tcell sel", role: "cell" }, cb));
    for (const [key] of COLUMNS) {
      const c = el("span", { class: `tcell c-${key}`, role: "cell" });
      if (key === "id") {
        const b = el("button", { type: "button", class: "linkish" });
        b.addEventListener("click", () => this.onFocusUav(r.dataset.id!));
        c.append(b);
      }
      r.append(c);
    }
    return r;
  }

  private renderWindow(_force = false): void {
    const w = rowWindow(this.body.scrollTop, this.body.clientHeight || 300, ROW_PX, this.rows.length);
    this.spacer.style.height = `${w.totalPx}px`;
    this.rowsEl.style.transform = `translateY(${w.offsetPx}px)`;
    const need = w.end - w.start;
    while (this.pool.length < need) {
      const r = this.rowEl();
      this.pool.push(r);
      this.rowsEl.append(r);
    }
    for (let k = 0; k < this.pool.length; k++) {
      const r = this.pool[k];
      if (k >= need) {
        r.hidden = true;
        continue;
      }
      r.hidden = false;
      const row = this.rows[w.start + k];
      r.dataset.id = row.id;
      r.className = `trow link-${row.link}${row.removed ? " removed" : ""}`;
      r.setAttribute("aria-rowindex", String(w.start + k + 2));
      const cells = r.children;
      const cb = cells[0].firstElementChild as HTMLInputElement;
      cb.checked = this.selected.has(row.id);
      cb.setAttribute("aria-label", `select ${row.id}`);
      setText(cells[1].firstElementChild!, row.id);
      setText(cells[2], Number.isFinite(row.slot) ? String(row.slot) : "—");
      setText(cells[3], row.removed ? "removed" : row.neighbours || "–");
      const tip = row.removed ? "removed from the formation by a re-plan: no slot" : row.neighbours;
      if ((cells[3] as HTMLElement).title !== tip) (cells[3] as HTMLElement).title = tip;
      setText(cells[4], row.mode);
      setText(cells[5], `${row.link} (${Number.isFinite(row.age_s) ? `${row.age_s.toFixed(1)} s` : "never"})`);
      setText(cells[6], fmt(row.radius_error_m, 2));
      setText(cells[7], fmt(row.spacing_error_deg, 2));
      setText(cells[8], fmt(row.airspeed_mps, 1));
      setText(cells[9], row.alerts || "–");
    }
  }

  /** The what-if of the open running mission without those of `ids` that fly it ("" when none does). */
  private async preview(ids: string[], verb: string): Promise<string | Node> {
    const m = this.mission;
    const flying = new Set(m?.uavs.map((u) => u.uav_id));
    const inIt = ids.filter((id) => flying.has(id));
    if (!m || m.state !== "running" || inIt.length === 0) return "";
    try {
      return previewElement(previewView(await this.api.releasePreview(m.id, inIt), m, verb));
    } catch (e) {
      return `No preview of the re-plan: ${e instanceof ApiError ? e.detail : String(e)}`;
    }
  }

  private async command(op: UavOp): Promise<void> {
    const ids = [...this.selected].sort();
    if (ids.length === 0) return;
    const leaves = op === "return" || op === "release";
    const ok = await this.confirmDialog(`${op[0].toUpperCase()}${op.slice(1)} ${ids.length} UAV${ids.length === 1 ? "" : "s"}?`, [
      `Send “${op}” to: ${ids.join(", ")}`,
      leaves ? "They leave the formation; the mission is re-planned without them." : "",
      leaves ? await this.preview(ids, op === "return" ? "returning" : "releasing") : "",
    ]);
    if (!ok) return;
    setText(this.results, `sending ${op} to ${ids.length} UAV(s)…`);
    const lines: string[] = [];
    const queue = [...ids];
    const worker = async () => {
      for (let id = queue.shift(); id !== undefined; id = queue.shift()) {
        try {
          const r = await this.api.command(id, op);
          lines.push(`${id}: ${op} ok${r.mode ? ` (mode ${r.mode})` : ""}`);
        } catch (e) {
          lines.push(`${id}: ${op} failed — ${e instanceof ApiError ? e.detail : String(e)}`);
        }
      }
    };
    await Promise.all(Array.from({ length: Math.min(8, ids.length) }, worker));
    lines.sort();
    this.results.replaceChildren(...lines.map((l) => el("div", { class: l.includes("failed") ? "bad" : "good", text: l })));
  }
}
