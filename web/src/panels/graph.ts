/**
 * The graph panel: the mission's information architecture from `GET /missions/{id}/graph` —
 * adjacency (a_ij = 1: i listens to j), Laplacian L = D − A, its eigenvalues and whether the
 * graph has a spanning tree. Large fleets show the figures but not matrices above 24 UAVs.
 */
import type { Graph } from "../api";
import { el } from "../dom";

const MATRIX_MAX = 24;

function matrix(ids: string[], rows: number[][], caption: string, digits: number): HTMLElement {
  const t = el("table", { class: "matrix" }, el("caption", { text: caption }));
  const head = el("tr", {}, el("th", { text: "" }), ...ids.map((id) => el("th", { scope: "col", text: id })));
  t.append(head);
  rows.forEach((r, i) => {
    t.append(el("tr", {}, el("th", { scope: "row", text: ids[i] }), ...r.map((v) => el("td", { class: v !== 0 ? "nz" : "", text: v.toFixed(digits) }))));
  });
  return t;
}

export class GraphPanel {
  readonly root = el("section", { class: "graph-panel", "aria-label": "Graph" });

  show(g: Graph | null, reason = ""): void {
    if (!g) {
      this.root.replaceChildren(el("p", { class: "muted", text: reason || "no mission selected" }));
      return;
    }
    const eig = g.eigenvalues.map(([re, im]) => (Math.abs(im) < 1e-9 ? re.toFixed(3) : `${re.toFixed(3)} ${im < 0 ? "−" : "+"} ${Math.abs(im).toFixed(3)}i`));
    const parts: HTMLElement[] = [
      el("p", {}, `${g.architecture}, ${g.ids.length} UAVs, slot order ${g.slot_ids.join(" → ")}`),
      el("p", { class: g.has_spanning_tree ? "good" : "bad", text: g.has_spanning_tree ? "has a spanning tree: yes" : "has a spanning tree: NO (the formation cannot agree)" }),
      el("p", {}, `eigenvalues of L: ${eig.join(", ")}`),
      el("p", {}, `in-degree: ${g.in_degree.join(", ")}`),
    ];
    if (g.ids.length <= MATRIX_MAX) {
      parts.push(matrix(g.ids, g.adjacency, "adjacency A (row i listens to column j)", 0));
      parts.push(matrix(g.ids, g.laplacian, "Laplacian L = D − A", 0));
    } else parts.push(el("p", { class: "muted", text: `matrices not shown above ${MATRIX_MAX} UAVs` }));
    this.root.replaceChildren(...parts);
  }
}
