/**
 * What the console must fetch again after the feed comes back or reports a loss
 * (docs/api.md "WebSocket /api/v1/ws"): pure decisions, wired by main.ts.
 *
 * - `server_info.session_id` is new at each server start: the same id after a reconnect means
 *   the same server process (only the frames in between are missing: fill the events gap with
 *   `GET .../events?after_id=`); a different id means the server restarted (missions may have
 *   been recovered, re-planned or ended: fetch the missions, the open one and its events again).
 * - a `dropped` notice names the ops lost, overall (`kinds`) and per mission (`missions`):
 *   lost `event`s of the open mission are filled by `after_id`; lost `station_event`s mean
 *   the missions list and the fleet of free UAVs must be read again.
 */

export type Resume = "first" | "reconnect" | "restart";

export class SessionWatch {
  /** The server's session id now ("" before the first `server_info`). */
  sessionId = "";
  /** How many times the server was seen to restart while this page was open. */
  restarts = 0;
  /** UNIX ms of the server's clock minus this page's, from the last `server_info` (NaN: unknown). */
  clockOffsetMs = NaN;

  /** A live status arrived: first connection, a reconnect to the same server, or a restarted server. */
  live(sessionId: string, serverTimeNs: number, nowMs: number): Resume {
    const before = this.sessionId;
    this.sessionId = sessionId;
    if (Number.isFinite(serverTimeNs)) this.clockOffsetMs = serverTimeNs / 1e6 - nowMs;
    if (before === "") return "first";
    if (before === sessionId) return "reconnect";
    this.restarts += 1;
    return "restart";
  }

  /** Words for the header: the session id's first 8 characters, and the restarts seen. */
  words(): string {
    if (!this.sessionId) return "server session: –";
    const id = this.sessionId.slice(0, 8);
    return this.restarts ? `server session ${id} (restarted ${this.restarts}×)` : `server session ${id}`;
  }
}

export interface DroppedNotice {
  count: number;
  kinds: Record<string, number>;
  missions: Record<string, Record<string, number>>;
}

/** What a `dropped` notice asks of the console showing mission `openId`. */
export function afterDropped(d: DroppedNotice, openId: string | null): { fillEvents: boolean; reloadStation: boolean } {
  const mine = openId ? d.missions[openId] : undefined;
  const fillEvents = openId !== null && ((mine?.event ?? 0) > 0 || (mine === undefined && (d.kinds.event ?? 0) > 0));
  return { fillEvents, reloadStation: (d.kinds.station_event ?? 0) > 0 };
}
