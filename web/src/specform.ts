/**
 * The mission-creation form: every MissionSpec field (DESIGN §3, protocol.mission) with its
 * unit, the target id, and live feasibility from `POST /api/v1/feasibility` (debounced 300 ms)
 * with each violated condition shown next to the field it names (feasibility.ts). UAVs are
 * one per line: `id x_m y_m [heading_rad [altitude_m]]` (ENU metres, radians from +x CCW).
 * A shipped preset (`GET /api/v1/presets`) fills every field (`fill`); the operator may then
 * change any of them before creating the mission.
 */
import { Api, ApiError, type Feasibility, type Preset, predictionWords } from "./api";
import { el, guard } from "./dom";
import { errorsByField, type FieldKey } from "./feasibility";

type Kind = "number" | "text" | "pair" | "bool" | "optional";
interface FieldDef {
  key: FieldKey;
  label: string;
  unit: string;
  kind: Kind | string[];
  value: string;
}

const DEFS: FieldDef[] = [
  { key: "name", label: "Name", unit: "", kind: "text", value: "console-mission" },
  { key: "architecture", label: "Architecture", unit: "", kind: ["ring", "chain"], value: "ring" },
  { key: "ordering", label: "Ordering", unit: "", kind: ["ccw", "as_listed"], value: "ccw" },
  { key: "standoff_radius_m", label: "Standoff radius r_d", unit: "m", kind: "number", value: "300" },
  { key: "nominal_airspeed_mps", label: "Nominal airspeed v0", unit: "m/s", kind: "number", value: "20" },
  { key: "airspeed_delta_max_mps", label: "Airspeed authority ΔV", unit: "m/s", kind: "number", value: "5" },
  { key: "airspeed_min_mps", label: "Airspeed min", unit: "m/s", kind: "number", value: "10" },
  { key: "airspeed_max_mps", label: "Airspeed max", unit: "m/s", kind: "number", value: "30" },
  { key: "turn_rate_max_radps", label: "Turn rate max", unit: "rad/s", kind: "number", value: "0.3" },
  { key: "heading_gain_per_s", label: "Heading gain", unit: "1/s", kind: "number", value: "0.5" },
  { key: "heading_capture", label: "Heading capture", unit: "", kind: ["saturated", "loiter"], value: "saturated" },
  { key: "target.position_m", label: "Target position x y", unit: "m (ENU)", kind: "pair", value: "0 0" },
  { key: "target.velocity_mps", label: "Target velocity vx vy", unit: "m/s (ENU)", kind: "pair", value: "0 0" },
  { key: "wind_mps", label: "Wind wx wy", unit: "m/s (ENU)", kind: "pair", value: "0 0" },
  { key: "adaptive.enabled", label: "Adaptive estimator", unit: "", kind: "bool", value: "false" },
  { key: "adaptive.bound_mps", label: "Estimator bound T*", unit: "m/s", kind: "number", value: "6" },
  { key: "adaptive.gamma", label: "Adaptation gain γ", unit: "1/(m·s)", kind: "number", value: "0.01" },
  { key: "adaptive.kappa", label: "Phase fraction κ", unit: "", kind: "number", value: "0.1" },
  { key: "adaptive.mu_th_m2", label: "Phase weight μ_θ (blank: r_d²)", unit: "m²", kind: "optional", value: "" },
  { key: "adaptive.capture_tolerance_rad", label: "Capture tolerance", unit: "rad", kind: "number", value: "0.017453" },
  { key: "origin.lat_deg", label: "Origin latitude", unit: "° WGS84", kind: "number", value: "47.397" },
  { key: "origin.lon_deg", label: "Origin longitude", unit: "° WGS84", kind: "number", value: "8.546" },
  { key: "origin.alt_m", label: "Origin altitude", unit: "m", kind: "number", value: "488" },
];

const DEFAULT_UAVS = "uav-1 500 500 0 120\nuav-2 -500 500 0 140\nuav-3 -500 -500 0 160\nuav-4 500 -500 0 180";

export class SpecForm {
  readonly root: HTMLElement;
  private inputs = new Map<FieldKey, HTMLInputElement | HTMLSelectElement | HTMLTextAreaElement>();
  private notes = new Map<FieldKey | "", HTMLElement>();
  private summary: HTMLElement;
  private submit: HTMLButtonElement;
  private targetId: HTMLInputElement;
  private preset: HTMLSelectElement;
  private presets = new Map<string, Preset>();
  private timer: ReturnType<typeof setTimeout> | null = null;
  private seq = 0;
  private feasible = false;
  private writeReason = "sign in";
  onCreated: (id: string) => void = () => undefined;

  constructor(private readonly api: Api) {
    const form = el("form", { class: "specform", "aria-label": "New mission" });
    this.summary = el("div", { class: "feas", role: "status", "aria-live": "polite" });
    const top = el("div", { class: "note bad", role: "alert" });
    this.notes.set("", top);
    this.preset = el("select", { id: "f-preset" }, el("option", { value: "", text: "— none: the fields below —" }));
    this.preset.addEventListener("change", () => {
      const p = this.presets.get(this.preset.value);
      if (p) this.fill(p.spec);
    });
    form.append(el("label", { for: "f-preset" }, "Preset"), this.preset, el("span", { class: "muted", id: "n-preset" }));
    form.append(this.summary, top);
    for (const d of DEFS) form.append(this.field(d));
    const uavs = el("textarea", { id: "f-uavs", rows: "5", spellcheck: "false" });
    uavs.value = DEFAULT_UAVS;
    this.inputs.set("uavs", uavs);
    const uavNote = el("div", { class: "note bad", id: "n-uavs" });
    this.notes.set("uavs", uavNote);
    form.append(el("label", { for: "f-uavs", class: "wide" }, "UAVs, one per line: id x y [heading [altitude]] (m, m, rad, m)"), uavs, uavNote);
    this.targetId = el("input", { id: "f-target-id", value: "target-1" });
    form.append(el("label", { for: "f-target-id" }, "Target id"), this.targetId, el("span", {}));
    this.submit = el("button", { type: "submit", text: "Create mission" });
    form.append(this.submit);
    form.addEventListener("input", () => this.schedule());
    form.addEventListener("change", () => this.schedule());
    form.addEventListener("submit", (e) => {
      e.preventDefault();
      void this.create();
    });
    this.root = form;
  }

  private field(d: FieldDef): DocumentFragment {
    const id = `f-${d.key.replace(".", "-")}`;
    let input: HTMLInputElement | HTMLSelectElement;
    if (Array.isArray(d.kind)) {
      input = el("select", { id });
      for (const o of d.kind) input.append(el("option", { value: o, text: o }));
      input.value = d.value;
    } else if (d.kind === "bool") {
      input = el("input", { id, type: "checkbox" });
      (input as HTMLInputElement).checked = d.value === "true";
    } else {
      input = el("input", { id, value: d.value, inputmode: d.kind === "text" ? "text" : "decimal", spellcheck: "false" });
    }
    this.inputs.set(d.key, input);
    const note = el("div", { class: "note bad", id: `n-${id}` });
    input.setAttribute("aria-describedby", note.id);
    this.notes.set(d.key, note);
    const f = document.createDocumentFragment();
    f.append(el("label", { for: id }, d.unit ? `${d.label} (${d.unit})` : d.label), input, note);
    return f;
  }

  /** Offer the shipped presets (once signed in). */
  async loadPresets(): Promise<void> {
    if (this.presets.size) return;
    let got: Preset[];
    try {
      got = (await this.api.presets()).presets;
    } catch (e) {
      this.root.querySelector("#n-preset")!.textContent = `no presets: ${e instanceof ApiError ? e.detail : String(e)}`;
      return;
    }
    for (const p of got) {
      this.presets.set(p.name, p);
      this.preset.append(el("option", { value: p.name, text: `${p.name} (${(p.spec.uavs as unknown[] | undefined)?.length ?? 0} UAVs, run ${p.duration_s} s)` }));
    }
  }

  /** Set every field from a MissionSpec (a preset's); fields it omits get their defaults. */
  fill(spec: Record<string, unknown>): void {
    const at = (path: string): unknown => {
      const [a, b] = path.split(".");
      const top = spec[a];
      return b === undefined ? top : top && typeof top === "object" ? (top as Record<string, unknown>)[b] : undefined;
    };
    for (const d of DEFS) {
      const input = this.inputs.get(d.key)!;
      const v = at(d.key);
      if (d.kind === "bool") (input as HTMLInputElement).checked = v === undefined ? d.value === "true" : v === true;
      else if (v === undefined || v === null) input.value = d.value;
      else input.value = Array.isArray(v) ? v.join(" ") : String(v);
    }
    const uavs = Array.isArray(spec.uavs) ? (spec.uavs as Record<string, unknown>[]) : [];
    this.inputs.get("uavs")!.value = uavs
      .map((u) => [u.id, ...((u.position_m as number[]) ?? []), u.heading_rad ?? (u.altitude_m !== undefined ? 0 : undefined), u.altitude_m].filter((x) => x !== undefined).join(" "))
      .join("\n");
    this.schedule();
  }

  setWriteReason(reason: string): void {
    this.writeReason = reason;
    this.updateSubmit();
  }

  private updateSubmit(): void {
    guard(this.submit, this.writeReason || (this.feasible ? "" : "the spec is not feasible: see the reasons beside the fields"));
  }

  /** The MissionSpec the form describes (numbers parsed; bad numbers are sent as text so the server names them). */
  spec(): Record<string, unknown> {
    const out: Record<string, unknown> = {};
    const put = (path: string, v: unknown) => {
      const [a, b] = path.split(".");
      if (b === undefined) out[a] = v;
      else out[a] = { ...((out[a] as Record<string, unknown>) ?? {}), [b]: v };
    };
    const asNum = (s: string): number | string => (s.trim() !== "" && Number.isFinite(Number(s)) ? Number(s) : s);
    for (const d of DEFS) {
      const input = this.inputs.get(d.key)!;
      const raw = input.value;
      if (d.kind === "bool") put(d.key, (input as HTMLInputElement).checked);
      else if (d.kind === "number") put(d.key, asNum(raw));
      else if (d.kind === "optional") put(d.key, raw.trim() === "" ? null : asNum(raw));
      else if (d.kind === "pair") put(d.key, raw.trim().split(/[\s,]+/).map(asNum));
      else put(d.key, raw);
    }
    const uavs = this.inputs.get("uavs")!.value.split("\n").map((l) => l.trim()).filter(Boolean).map((line) => {
      const [id, x, y, h, alt] = line.split(/[\s,]+/);
      const u: Record<string, unknown> = { id, position_m: [asNum(x ?? ""), asNum(y ?? "")] };
      if (h !== undefined) u.heading_rad = asNum(h);
      if (alt !== undefined) u.altitude_m = asNum(alt);
      return u;
    });
    out.uavs = uavs;
    return out;
  }

  schedule(): void {
    if (this.timer !== null) clearTimeout(this.timer);
    this.timer = setTimeout(() => void this.check(), 300);
  }

  /** Ask the server; the newest answer wins (an older one arriving late is ignored). */
  async check(): Promise<Feasibility | null> {
    const n = ++this.seq;
    let r: Feasibility;
    try {
      r = await this.api.feasibility(this.spec());
    } catch (e) {
      if (n !== this.seq) return null;
      this.show({ feasible: false, errors: [{ loc: "", msg: e instanceof ApiError ? e.detail : String(e) }], warnings: [] });
      return null;
    }
    if (n === this.seq) this.show(r);
    return r;
  }

  private show(r: Feasibility): void {
    this.feasible = r.feasible;
    const by = errorsByField(r.errors);
    for (const [k, note] of this.notes) {
      const msgs = by.get(k) ?? [];
      note.textContent = msgs.join(" · ");
      const input = k ? this.inputs.get(k) : undefined;
      if (input) input.setAttribute("aria-invalid", msgs.length ? "true" : "false");
    }
    this.summary.className = `feas ${r.feasible ? "good" : "bad"}`;
    this.summary.textContent = r.feasible
      ? `feasible: spacing ${r.spacing_deg?.toFixed(1)}°, slot order ${r.slot_order?.join(" → ")}; ${predictionWords(r.predicted_convergence)}${r.warnings.length ? ` — warnings: ${r.warnings.join("; ")}` : ""}`
      : `not feasible: ${r.errors.length} problem${r.errors.length === 1 ? "" : "s"}`;
    this.updateSubmit();
  }

  private async create(): Promise<void> {
    try {
      const m = await this.api.createMission(this.spec(), this.targetId.value.trim() || "target-1");
      this.summary.textContent = `created ${m.id} (${m.state})`;
      this.onCreated(m.id);
    } catch (e) {
      this.notes.get("")!.textContent = e instanceof ApiError ? e.detail : String(e);
    }
  }
}
