/**
 * Which MissionSpec fields a feasibility error belongs to (`POST /api/v1/feasibility` →
 * `errors: [{loc, msg}]`). A field error has a `loc` ("standoff_radius_m", "uavs.0.position_m");
 * a CONTROL_SPEC §8 condition has an empty `loc` and names its fields in the condition
 * ("infeasible: (nominal_airspeed_mps + airspeed_delta_max_mps)/standoff_radius_m <= ..."), so
 * it is shown next to each field it names. Pure; the form uses it.
 */
export const FIELD_KEYS = [
  "name", "architecture", "ordering", "standoff_radius_m", "nominal_airspeed_mps", "airspeed_delta_max_mps",
  "airspeed_min_mps", "airspeed_max_mps", "turn_rate_max_radps", "heading_gain_per_s", "heading_capture",
  "target.position_m", "target.velocity_mps", "wind_mps", "adaptive.enabled", "adaptive.bound_mps", "adaptive.gamma",
  "adaptive.kappa", "adaptive.mu_th_m2", "adaptive.capture_tolerance_rad", "origin.lat_deg", "origin.lon_deg",
  "origin.alt_m", "uavs",
] as const;
export type FieldKey = (typeof FIELD_KEYS)[number];

/** Words in a condition that stand for a field without naming it. */
const ALIASES: [RegExp, FieldKey[]][] = [
  [/target velocity|\bT\b|\|T\|/, ["target.velocity_mps", "wind_mps"]],
  [/\bwind\b/, ["wind_mps"]],
  [/\bT\*|bound_mps/, ["adaptive.bound_mps"]],
  [/\bgamma\b/, ["adaptive.gamma"]],
  [/\bturn_rate_max\b/, ["turn_rate_max_radps"]],
  [/\bairspeed_max\b/, ["airspeed_max_mps"]],
  [/\bairspeed_min\b/, ["airspeed_min_mps"]],
  [/\bv0\b|\bv\b/, ["nominal_airspeed_mps"]],
  [/\brd\b/, ["standoff_radius_m"]],
];

export function fieldsOf(loc: string, msg: string): FieldKey[] {
  if (loc) {
    const parts = loc.split(".");
    if (parts[0] === "uavs") return ["uavs"];
    const two = parts.slice(0, 2).join(".");
    if ((FIELD_KEYS as readonly string[]).includes(two)) return [two as FieldKey];
    if ((FIELD_KEYS as readonly string[]).includes(parts[0])) return [parts[0] as FieldKey];
    return [];
  }
  const condition = msg.replace(/^infeasible:\s*/, "").split(": ")[0];
  const out = new Set<FieldKey>();
  for (const k of FIELD_KEYS) {
    const leaf = k.includes(".") ? k.split(".")[1] : k;
    if (condition.includes(k) || (leaf.length > 6 && condition.includes(leaf))) out.add(k);
  }
  if (out.size === 0) for (const [re, keys] of ALIASES) if (re.test(condition)) keys.forEach((k) => out.add(k));
  if (/uavs\[\d+\]/.test(msg)) out.add("uavs");
  return [...out];
}

/** Errors grouped by field; those that name no field go under "" (shown at the form's top). */
export function errorsByField(errors: { loc: string; msg: string }[]): Map<FieldKey | "", string[]> {
  const out = new Map<FieldKey | "", string[]>();
  for (const e of errors) {
    const msg = e.msg.replace(/^Value error, /, "");
    const keys = fieldsOf(e.loc, msg);
    for (const k of keys.length ? keys : [""] as const) out.set(k, [...(out.get(k) ?? []), msg]);
  }
  return out;
}
