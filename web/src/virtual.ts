/**
 * Windowing for a virtualised list of fixed-height rows: which rows to put in the DOM for a
 * scroll position. Pure; the fleet table uses it so that 1000 UAVs cost ~30 row elements.
 */
export interface RowWindow {
  /** First row index rendered (inclusive) and last (exclusive). */
  start: number;
  end: number;
  /** Pixel offset of row `start` from the top of the list. */
  offsetPx: number;
  /** Height of the whole list (px), for the scroll spacer. */
  totalPx: number;
}

export function rowWindow(scrollTopPx: number, viewportPx: number, rowPx: number, rows: number, overscan = 4): RowWindow {
  if (rows <= 0 || rowPx <= 0) return { start: 0, end: 0, offsetPx: 0, totalPx: 0 };
  const totalPx = rows * rowPx;
  const top = Math.min(Math.max(0, scrollTopPx), Math.max(0, totalPx - viewportPx));
  const first = Math.floor(top / rowPx);
  const visible = Math.ceil(Math.max(0, viewportPx) / rowPx) + 1;
  const start = Math.max(0, first - overscan);
  const end = Math.min(rows, first + visible + overscan);
  return { start, end, offsetPx: start * rowPx, totalPx };
}
