/**
 * Which heavy job an animation frame runs besides the map (issue 14: p95 frame time). At most one
 * per frame: the map's redraw first (the caller's), else the panels (every 250 ms), else the next of
 * the charts in turn (each every 500 ms). A job kept waiting a whole second runs anyway, so a map
 * redrawn every frame while the view is dragged does not starve the panels or the charts.
 */
export type FrameJob = "panels" | "chart" | null;

export class FrameJobs {
  private lastPanels = 0;
  private lastCharts = 0;
  private lastHidden = 0;
  /** The chart the next "chart" job updates (0 … charts - 1). */
  chartTurn = 0;

  constructor(private readonly charts: number) {}

  /** The job for the frame at ``now`` (ms) whose map did (``mapDrew``) or did not redraw. */
  next(now: number, mapDrew: boolean): FrameJob {
    if (now - this.lastPanels > (mapDrew ? 1000 : 250)) {
      this.lastPanels = now;
      return "panels";
    }
    const chartsDue = this.chartTurn > 0 || now - this.lastCharts > 500;
    if ((!mapDrew && chartsDue) || now - this.lastCharts > 1000) {
      if (this.chartTurn === 0) this.lastCharts = now;
      return "chart";
    }
    return null;
  }

  /** Hand out the chart to update now and move the turn on. */
  takeChart(): number {
    const turn = this.chartTurn;
    this.chartTurn = (turn + 1) % this.charts;
    return turn;
  }

  /** Whether a panels job should refresh hidden panels too (every 2 s; route() redraws one when shown). */
  hiddenDue(now: number): boolean {
    if (now - this.lastHidden <= 2000) return false;
    this.lastHidden = now;
    return true;
  }
}
