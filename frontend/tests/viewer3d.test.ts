import { describe, expect, it } from "vitest";
import { MAX_VIEWER_SCANS, viewerRange, viewerRequest } from "../src/viewer3d";

describe("viewerRange", () => {
  it("uses the selection in either drag direction", () => {
    expect(viewerRange({ first: 70, last: 40 }, 5, 120)).toEqual([40, 70]);
  });
  it("falls back to ten scans around the current one, inside the dataset", () => {
    expect(viewerRange(null, 50, 120)).toEqual([40, 60]);
    expect(viewerRange(null, 3, 120)).toEqual([1, 13]);
    expect(viewerRange(null, 118, 120)).toEqual([108, 120]);
  });
  it("clips long selections to the server's limit", () => {
    expect(viewerRange({ first: 1, last: 924 }, 1, 924)).toEqual([1, MAX_VIEWER_SCANS]);
    expect(viewerRange({ first: 10, last: 30 }, 1, 924, 5)).toEqual([10, 14]);
  });
});

describe("viewerRequest", () => {
  it("sends the visible other trajectories, not the reference twice nor stream layers", () => {
    expect(viewerRequest(3, [5, 9], ["ref", "traj-7", "odometry", "traj-3", "traj-5", "traj-7"])).toEqual({
      trajectory_id: 3, first: 5, last: 9, extra_trajectory_ids: [5, 7],
    });
  });
});
