/**
 * What-if before a release (or return): the answer of `POST /missions/{id}/release-preview`
 * (docs/api.md) turned into what the confirmation dialog shows — the survivors' slot order,
 * θ_d, who listens to whom (and who gets a new assignment), the graph's Laplacian eigenvalues
 * and spanning tree, and the predicted spacing convergence. The server computes it with the
 * re-plan's own function, so the dialog shows what the release will do. `previewView` is pure
 * (tested without a DOM); `previewElement` renders it.
 */
import { type Mission, type Prediction, predictionWords } from "./api";
import { el } from "./dom";

export interface ReleasePreview {
  mission_id: string;
  plan_version: number;
  removed: string[];
  outcome: "replanned" | "replan_failed" | "aborted";
  error: string | null;
  t_s: number;
  slot_ids: string[];
  theta_d_rad: number | null;
  theta_d_deg: number | null;
  plans: { uav_id: string; slot: number; neighbour_ids: string[]; changes: boolean }[];
  graph: { kind: string; eigenvalues: [number, number][]; has_spanning_tree: boolean } | null;
  predicted_convergence: Prediction | null;
  prediction_from: "current positions" | "spec start positions" | null;
}

export interface PreviewRow {
  uav: string;
  slot: string;
  /** "uav-4, uav-2" or "— (leads)" for a chain's leader. */
  listensTo: string;
  /** "new assignment" when the re-plan sends it one, "unchanged" otherwise. */
  change: string;
}

export interface PreviewView {
  /** One sentence per line: the outcome, θ_d and the order, the graph, the prediction. */
  lines: string[];
  rows: PreviewRow[];
  /** True when the release would abort the mission or leave a formation that cannot fly. */
  warning: boolean;
}

/** Eigenvalues as "0, 3, 3" (real parts, 3 digits; an imaginary part shown as ± j). */
export function eigenWords(ev: [number, number][]): string {
  const n = (v: number) => (Math.abs(v) < 5e-4 ? "0" : String(Number(v.toFixed(3))));
  return ev.map(([re, im]) => (Math.abs(im) < 5e-4 ? n(re) : `${n(re)} ± ${n(Math.abs(im))}j`)).join(", ");
}

/** What the dialog shows for `p`; `mission`: the open mission, for θ_d before (its first active UAV's);
 * `verb`: how the UAVs leave ("releasing", "returning"). */
export function previewView(p: ReleasePreview, mission: Mission | null, verb = "releasing"): PreviewView {
  const gone = p.removed.join(", ");
  if (p.outcome === "aborted") {
    return { lines: [`${verb[0].toUpperCase()}${verb.slice(1)} ${gone} leaves no UAV: mission ${p.mission_id} would be aborted.`], rows: [], warning: true };
  }
  if (p.outcome === "replan_failed") {
    return { lines: [`The re-plan without ${gone} would fail: ${p.error ?? "refused"}. The others would keep their current assignments.`], rows: [], warning: true };
  }
  const before = mission?.uavs.find((u) => u.active)?.spacing_deg;
  const theta = p.theta_d_deg ?? NaN;
  const lines = [
    `After ${verb} ${gone}: ${p.slot_ids.length} UAV${p.slot_ids.length === 1 ? "" : "s"} in slot order ${p.slot_ids.join(" → ")}.`,
    `θ_d ${before !== undefined ? `${before.toFixed(1)}° → ` : ""}${theta.toFixed(1)}°.`,
  ];
  if (p.graph) {
    lines.push(`Graph: ${p.graph.kind}, Laplacian eigenvalues ${eigenWords(p.graph.eigenvalues)}; spanning tree: ${p.graph.has_spanning_tree ? "yes" : "NO"}.`);
  }
  if (p.predicted_convergence) {
    lines.push(`${predictionWords(p.predicted_convergence)}, from ${p.prediction_from ?? "now"}.`);
  } else if (p.slot_ids.length === 1) {
    lines.push("One UAV left: no spacing to converge.");
  }
  const rows = p.plans.map((q) => ({
    uav: q.uav_id,
    slot: String(q.slot),
    listensTo: q.neighbour_ids.length ? q.neighbour_ids.join(", ") : "— (leads)",
    change: q.changes ? "new assignment" : "unchanged",
  }));
  return { lines, rows, warning: p.graph !== null && !p.graph.has_spanning_tree };
}

/** The preview as a dialog section: its lines and a table of the survivors. */
export function previewElement(view: PreviewView): HTMLElement {
  const box = el("section", { class: `preview${view.warning ? " warn" : ""}`, "aria-label": "Release preview" });
  box.append(el("h3", { text: "What-if: the formation without them (as the re-plan will make it)" }), ...view.lines.map((l) => el("p", { text: l })));
  if (view.rows.length) {
    const head = el("tr", {}, ...["UAV", "slot", "listens to", "re-plan"].map((h) => el("th", { text: h, scope: "col" })));
    const body = view.rows.map((r) => el("tr", {}, ...[r.uav, r.slot, r.listensTo, r.change].map((t) => el("td", { text: t }))));
    box.append(el("table", { class: "preview-table" }, el("thead", {}, head), el("tbody", {}, ...body)));
  }
  return box;
}
