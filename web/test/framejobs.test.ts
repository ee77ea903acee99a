import { describe, expect, it } from "vitest";
import { FrameJobs } from "../src/framejobs";

describe("one heavy job per frame", () => {
  it("panels every 250 ms, else the charts in turn once 500 ms are up, nothing while neither is due", () => {
    const jobs = new FrameJobs(5);
    const got: string[] = [];
    for (let now = 16; now <= 800; now += 16) {
      const job = jobs.next(now, false);
      if (job === "chart") got.push(`chart${jobs.takeChart()}@${now}`);
      else if (job === "panels") got.push(`panels@${now}`);
    }
    expect(got.slice(0, 8)).toEqual([
      "panels@256", "panels@512", "chart0@528", "chart1@544", "chart2@560", "chart3@576", "chart4@592", "panels@768",
    ]);
  });

  it("a map redrawn every frame delays the panels and each chart to once a second, never for ever", () => {
    const jobs = new FrameJobs(2);
    const got: string[] = [];
    for (let now = 16; now <= 2100; now += 16) {
      const job = jobs.next(now, true);
      if (job) got.push(job === "chart" ? `chart${jobs.takeChart()}@${now}` : `panels@${now}`);
    }
    expect(got).toEqual(["panels@1008", "chart0@1024", "panels@2016", "chart1@2032", "chart0@2048"]);
  });

  it("hidden panels are refreshed every 2 s", () => {
    const jobs = new FrameJobs(1);
    expect([100, 2000, 2100, 4000, 4101].map((t) => jobs.hiddenDue(t))).toEqual([false, false, true, false, true]);
  });
});
