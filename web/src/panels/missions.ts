/**
 * Missions: the list with each one's state (a click opens it on the map and in the panels),
 * and the lifecycle controls of the open mission — start (with its time scale), abort,
 * complete, delete — each disabled with the reason when the role or the mission's state does
 * not allow it (docs/api.md: start needs draft or assigned; delete needs draft, completed or
 * aborted). The creation form is specform.ts. Below the list: the UAVs in no mission, with
 * their link, kept by the station channel's `uav.*` events (main.ts), not by polling.
 */
import { Api, ApiError, type Link, type Mission } from "../api";
import { el, guard } from "../dom";

export class MissionsPanel {
  readonly root: HTMLElement;
  private list: HTMLElement;
  private actions: HTMLElement;
  private result: HTMLElement;
  private start: HTMLButtonElement;
  private abort: HTMLButtonElement;
  private complete: HTMLButtonElement;
  private remove: HTMLButtonElement;
  private timeScale: HTMLInputElement;
  private title: HTMLElement;
  private free: HTMLElement;
  private writeReason = "sign in";
  missions: Mission[] = [];
  current: Mission | null = null;
  onOpen: (id: string) => void = () => undefined;
  onChanged: () => void = () => undefined;

  constructor(
    private readonly api: Api,
    private readonly confirmDialog: (title: string, lines: string[]) => Promise<boolean>,
  ) {
    this.list = el("ul", { class: "missions", "aria-label": "Missions" });
    this.title = el("h3", { text: "no mission open" });
    this.timeScale = el("input", { id: "time-scale", value: "1", inputmode: "decimal", size: "5" });
    this.start = el("button", { type: "button", text: "Start mission" });
    this.abort = el("button", { type: "button", text: "Abort mission", class: "danger" });
    this.complete = el("button", { type: "button", text: "Complete mission" });
    this.remove = el("button", { type: "button", text: "Delete mission", class: "danger" });
    this.result = el("div", { class: "results", role: "status", "aria-live": "polite" });
    this.start.addEventListener("click", () => void this.run("start"));
    this.abort.addEventListener("click", () => void this.run("abort"));
    this.complete.addEventListener("click", () => void this.run("complete"));
    this.remove.addEventListener("click", () => void this.run("delete"));
    this.actions = el(
      "div",
      { class: "ops" },
      el("label", { for: "time-scale" }, "Time scale (mission s per wall s)"),
      this.timeScale,
      this.start,
      this.abort,
      this.complete,
      this.remove,
    );
    this.free = el("ul", { class: "free-uavs", "aria-label": "UAVs in no mission" });
    this.root = el(
      "section",
      { class: "missions-panel", "aria-label": "Missions panel" },
      this.title,
      this.actions,
      this.result,
      el("h3", { text: "All missions" }),
      this.list,
      el("h3", { text: "UAVs in no mission" }),
      this.free,
    );
  }

  setWriteReason(reason: string): void {
    this.writeReason = reason;
    this.updateButtons();
  }

  private updateButtons(): void {
    const st = this.current?.state;
    const none = this.current ? "" : "open a mission first";
    const need = (ok: boolean, why: string) => this.writeReason || none || (ok ? "" : why);
    guard(this.start, need(st === "draft" || st === "assigned", `cannot start: the mission is ${st} (needs draft or assigned)`));
    guard(this.abort, need(st === "running" || st === "assigned", `nothing to abort: the mission is ${st}`));
    guard(this.complete, need(st === "running", `cannot complete: the mission is ${st} (needs running)`));
    guard(this.remove, need(st === "draft" || st === "completed" || st === "aborted", `cannot delete: the mission is ${st}`));
    guard(this.timeScale, this.start.disabled ? this.start.title : "");
  }

  show(missions: Mission[], current: Mission | null): void {
    this.missions = missions;
    this.current = current;
    this.title.textContent = current ? `${current.name} — ${current.id} — ${current.state}` : "no mission open";
    this.list.replaceChildren(
      ...(missions.length
        ? [...missions].reverse().map((m) => {
            const b = el("button", { type: "button", class: `linkish${m.id === current?.id ? " current" : ""}`, text: `${m.name} (${m.id}) — ${m.state}, ${m.spec.uavs ? (m.spec.uavs as unknown[]).length : 0} UAVs` });
            b.addEventListener("click", () => this.onOpen(m.id));
            return el("li", { class: `state-${m.state}` }, b);
          })
        : [el("li", { class: "muted", text: "no missions yet: create one below" })]),
    );
    this.updateButtons();
  }

  /** The UAVs in no mission and their link (null: heard in the past, not since the server started). */
  showFree(free: Map<string, Link | null>): void {
    const ids = [...free.keys()].sort();
    this.free.replaceChildren(
      ...(ids.length
        ? ids.map((id) => el("li", { class: `link-${free.get(id) ?? "lost"}`, "data-id": id, text: `${id}: ${free.get(id) ?? "not heard since start"}` }))
        : [el("li", { class: "muted", text: "none" })]),
    );
  }

  private async run(op: "start" | "abort" | "complete" | "delete"): Promise<void> {
    const m = this.current;
    if (!m) return;
    const ts = Number(this.timeScale.value);
    if (op === "start" && !(ts > 0 && ts <= 1000)) {
      this.result.textContent = `time scale must be a number in (0, 1000], not ${JSON.stringify(this.timeScale.value)}`;
      return;
    }
    if (op !== "start") {
      const ok = await this.confirmDialog(`${op[0].toUpperCase()}${op.slice(1)} mission ${m.id}?`, [`${m.name}: ${m.uavs.length || (m.spec.uavs as unknown[])?.length || 0} UAVs`]);
      if (!ok) return;
    }
    this.result.textContent = `${op} ${m.id}…`;
    try {
      if (op === "start") {
        const r = await this.api.start(m.id, ts);
        const lines = Object.values(r.results).map((x) => `${x.uav_id}: ${x.op} ${x.outcome}${x.reason ? ` (${x.reason})` : ""}`);
        this.result.textContent = `started ${m.id} at time scale ${ts}. ${lines.join("; ")}`;
      } else if (op === "abort") {
        await this.api.abort(m.id);
        this.result.textContent = `aborted ${m.id}`;
      } else if (op === "complete") {
        await this.api.complete(m.id);
        this.result.textContent = `completed ${m.id}`;
      } else {
        await this.api.deleteMission(m.id);
        this.result.textContent = `deleted ${m.id}`;
      }
    } catch (e) {
      const results = e instanceof ApiError && e.body.results ? ` ${JSON.stringify(e.body.results)}` : "";
      this.result.textContent = `${op} refused: ${e instanceof ApiError ? e.detail : String(e)}${results}`;
    }
    this.onChanged();
  }
}
