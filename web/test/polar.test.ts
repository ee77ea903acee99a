import { describe, expect, it } from "vitest";
import { gapColour } from "../src/panels/polar";

describe("phase-gap colours", () => {
  it("green within 1°, amber within 10°, red beyond, either sign", () => {
    expect([0, 0.99, -0.5].map(gapColour)).toEqual(["#4caf50", "#4caf50", "#4caf50"]);
    expect([1, -9.9, 5].map(gapColour)).toEqual(["#ffb020", "#ffb020", "#ffb020"]);
    expect([10, -45, 180].map(gapColour)).toEqual(["#ef5350", "#ef5350", "#ef5350"]);
  });
});
