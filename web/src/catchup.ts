/**
 * Fetching what the feed did not deliver (resync.ts decides when): a mission's stored events,
 * the gap after the newest one held (`after_id`), and the UAVs in no mission, which the station
 * channel's `uav.*` events then keep current (docs/api.md "WebSocket", the station channel).
 */
import type { Api, Link, MissionEvent } from "./api";
import type { Store } from "./store";

const PAGE = 1000;
const FREE_LINK: Record<string, Link | null> = { "uav.discovered": "active", "uav.active": "active", "uav.stale": "stale", "uav.lost": "lost" };

export class CatchUp {
  /** The UAVs in no mission and their link. */
  readonly free = new Map<string, Link | null>();
  private filling = false;

  constructor(
    private readonly api: Api,
    private readonly store: Store,
    private readonly openId: () => string | null,
    private readonly showFree: (free: Map<string, Link | null>) => void,
  ) {}

  /** Every stored event of mission `id` (up to PAGE; the feed delivers the later ones). */
  async loadEvents(id: string): Promise<void> {
    try {
      const got = (await this.api.events(id, PAGE)).events;
      if (id === this.openId()) for (const e of got) this.store.applyEvent(e);
    } catch {
      /* the feed still delivers new events */
    }
  }

  /** The events stored after the newest one held: what a reconnect or a `dropped` notice lost. */
  async fillEvents(id: string): Promise<void> {
    if (this.filling) return;
    this.filling = true;
    try {
      for (let page = 0; page < 20; page++) {
        const after = this.store.lastEventId >= 0 ? this.store.lastEventId : null;
        const got = (await this.api.events(id, PAGE, after)).events;
        if (id !== this.openId()) return;
        for (const e of got) this.store.applyEvent(e);
        this.store.gapsFilled += got.length;
        if (got.length < PAGE) break;
      }
    } catch {
      /* the next notice or reconnect tries again */
    } finally {
      this.filling = false;
    }
  }

  /** The UAVs in no mission, read once per (re)connection or formation change. */
  async refreshFree(): Promise<void> {
    try {
      const got = (await this.api.uavs()).uavs;
      this.free.clear();
      for (const u of got) if (u.missions.length === 0) this.free.set(u.uav_id, u.link);
    } catch {
      return;
    }
    this.showFree(this.free);
  }

  /** A station `uav.*` event of a UAV in no mission: its link changed (or it was removed). */
  onFreeUavEvent(e: MissionEvent): void {
    const uav = typeof e.detail?.uav_id === "string" ? e.detail.uav_id : null;
    if (!uav) return;
    if (e.type === "uav.removed") this.free.delete(uav);
    else if (e.type in FREE_LINK) this.free.set(uav, FREE_LINK[e.type]);
    else return;
    this.showFree(this.free);
  }
}
