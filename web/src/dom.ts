/** Small DOM helpers: element creation, text that is only written when it changed. */
export function el<K extends keyof HTMLElementTagNameMap>(
  tag: K,
  attrs: Record<string, string> = {},
  ...children: (Node | string)[]
): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

export function setText(e: Element, text: string): void {
  if (e.textContent !== text) e.textContent = text;
}

/** Enable or disable a control; a disabled one carries the reason as its tooltip. */
export function guard(e: HTMLButtonElement | HTMLInputElement | HTMLSelectElement, reason: string): void {
  e.disabled = reason !== "";
  if (reason) e.title = reason;
  else e.removeAttribute("title");
}

export function fmt(v: number, digits = 1): string {
  return Number.isFinite(v) ? v.toFixed(digits) : "–";
}
