/**
 * The ids and modes of a `state` frame sent once, not every frame: a mission's frames list the
 * same UAVs in the same order (the server sorts them by id) in the same modes for minutes, and
 * cloning 2 × 1000 strings into the page every frame cost the page's thread more than the
 * numbers did. The worker `shrink`s a frame whose ids (or modes) equal the previous frame's of the
 * same mission to an empty array and a flag; the page `expand`s it back to the very array it
 * holds, so the store can tell "the same UAVs as last frame" by identity and skip its id lookups.
 * Both sides see every state frame in order (postMessage), so they stay in step.
 */
import type { StateColumns } from "./frames";

function same(a: string[], b: string[]): boolean {
  if (a.length !== b.length) return false;
  for (let i = 0; i < a.length; i++) if (a[i] !== b[i]) return false;
  return true;
}

export class ColumnMemo {
  private last = new Map<string, { ids: string[]; modes: string[] }>();

  /** Worker side: ids / modes equal to the previous frame's of `missionId` become [] with a flag. */
  shrink(missionId: string, c: StateColumns): void {
    const prev = this.last.get(missionId);
    this.last.set(missionId, { ids: c.ids, modes: c.modes });
    c.sameIds = prev !== undefined && same(prev.ids, c.ids);
    c.sameModes = prev !== undefined && same(prev.modes, c.modes);
    if (c.sameIds) c.ids = [];
    if (c.sameModes) c.modes = [];
  }

  /** Page side: a shrunk frame made whole again, its ids / modes the arrays of the frame before. */
  expand(missionId: string, c: StateColumns): StateColumns {
    const prev = this.last.get(missionId);
    if ((c.sameIds || c.sameModes) && !prev) throw new Error(`state frame of ${missionId} refers to a frame this page never got`);
    if (c.sameIds) c.ids = prev!.ids;
    if (c.sameModes) c.modes = prev!.modes;
    this.last.set(missionId, { ids: c.ids, modes: c.modes });
    return c;
  }
}
