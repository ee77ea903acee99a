/**
 * Sign-in and role (docs/api.md "Authentication and roles"). The token is kept in
 * sessionStorage (this tab only), never in the page URL.
 *
 * The role is the API's word: `GET /api/v1/whoami` (any valid token; a 401 names why a token
 * is refused) answers the token's name, role and id. A 403 of any later call names the role
 * too ("role viewer may not ..."), which `roleFromForbidden` reads.
 *
 * On the WebSocket the token travels as a subprotocol (`skyring.v1`, `bearer.<token>`), never
 * in a URL; a token that is not a valid subprotocol word (RFC 6455 §4.1: an RFC 7230 token)
 * uses a one-use ticket from `POST /api/v1/ws-tickets` instead (`wsLogin`).
 */
import type { Api, Role, Whoami } from "./api";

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

/** The caller (`GET /api/v1/whoami`); throws the ApiError of a refused token (401) or of an unreachable server. */
export async function whoami(api: Api): Promise<Whoami> {
  const w = await api.whoami();
  if (!(w.role in RANK)) throw new Error(`the server named an unknown role ${JSON.stringify(w.role)}`);
  return w;
}

const SUBPROTOCOL_WORD = /^[!#$%&'*+\-.^_`|~0-9A-Za-z]+$/;

/** Whether `bearer.<token>` is a valid WebSocket subprotocol (else the console uses a ticket). */
export function subprotocolSafe(token: string): boolean {
  return SUBPROTOCOL_WORD.test(token);
}

/** The subprotocols that log in with `token` (docs/api.md "WebSocket", login 2). */
export function bearerProtocols(token: string): string[] {
  return ["skyring.v1", `bearer.${token}`];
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
