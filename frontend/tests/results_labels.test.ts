import { describe, expect, it } from "vitest";
import { alignmentText, methodLabel } from "../src/pages/results";

describe("results page labels", () => {
  it("names a submission by its author and a server run without doubled parentheses", () => {
    expect(methodLabel({ method: "my-slam", user: "carol" })).toBe("my-slam (carol)");
    expect(methodLabel({ method: "metascan-lum", user: "(server)" })).toBe("metascan-lum (server)");
  });
  it("says how a score was aligned", () => {
    expect(alignmentText({ method: "start-pose", source: "dataset start pose" })).toBe("known start pose (dataset start pose)");
    expect(alignmentText({ method: "none" })).toBe("none (map frame)");
    expect(alignmentText(null)).toBe("");
  });
});
