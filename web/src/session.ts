/**
 * Sign-in and role (docs/api.md "Authentication and roles"). The token is kept in
 * sessionStorage (this tab only), never in the page URL.
 *
 * The API has no "who am I" route yet, so the role is derived from what the API allows:
 * `GET /api/v1/missions` (viewer) checks the token (401 names why it is refused), then
 * `GET /api/v1/tokens` (admin, a read: nothing is written or audited) answers 200 for an admin
 * and otherwise 403 whose detail names the caller's role ("role viewer may not GET
 * /api/v1/tokens; needs admin"). When a whoami route exists, `probeRole` is the one place to
 * change.
 */
import { Api, ApiError, type Role } from "./api";

const KEY = "skyring.console.token";
const RANK: Record<Role, number> = { viewer: 0, operator: 1, admin: 2 };

export interface StorageLike {
  getItem(k: string): string | null;
  setItem(k: string, v: string): void;
  removeItem(k: string): void;
}

export function loadToken(storage: StorageLike): string | null {
  return storage.getItem(KEY);
}
export function saveToken(storage: StorageLike, token: string): void {
  storage.setItem(KEY, token);
}
export function clearToken(storage: StorageLike): void {
  storage.removeItem(KEY);
}

/** The role named by a 403 detail of the API ("role viewer may not ..."), or null. */
export function roleFromForbidden(detail: string): Role | null {
  const m = /^role (viewer|operator|admin) may not/.exec(detail);
  return m ? (m[1] as Role) : null;
}

/** The caller's role; throws the ApiError of a refused token (401) or of an unreachable server. */
export async function probeRole(api: Api): Promise<Role> {
  await api.request("GET", "/api/v1/missions?limit=1");
  try {
    await api.tokens();
    return "admin";
  } catch (e) {
    if (e instanceof ApiError && e.status === 403) {
      const role = roleFromForbidden(e.detail);
      if (role) return role;
    }
    throw e;
  }
}

/** What each guarded control needs (docs/api.md table of roles). */
export const NEEDS = {
  missionWrite: "operator",
  uavCommand: "operator",
  read: "viewer",
} as const satisfies Record<string, Role>;

export function allows(have: Role | null, need: Role): boolean {
  return have !== null && RANK[have] >= RANK[need];
}

/** The tooltip of a control the role may not use, or "" when it may. */
export function refusal(have: Role | null, need: Role): string {
  if (allows(have, need)) return "";
  return have === null ? `sign in as ${need} or above` : `needs the ${need} role; you are signed in as ${have}`;
}
