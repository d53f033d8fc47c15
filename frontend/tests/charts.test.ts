import { describe, expect, it } from "vitest";
import { type ChartSpec, alignToScans, chartSvg, invalidRanges, maxShown } from "../src/charts";

describe("the combined error charts", () => {
  it("shades the scans outside the mask's valid ranges", () => {
    expect(invalidRanges([[1, 49], [61, 120]], 120)).toEqual([[50, 60]]);
    expect(invalidRanges([[10, 20], [5, 12]], 30)).toEqual([[1, 4], [21, 30]]);
    expect(invalidRanges([], 5)).toEqual([[1, 5]]);
    expect(invalidRanges([[1, 5]], 5)).toEqual([]);
  });

  it("puts each method's scored scans on the common axis, gaps as null", () => {
    expect(alignToScans([2, 3, 5], [0.1, 0.2, NaN], 5)).toEqual([null, 0.1, 0.2, null, null]);
  });

  it("exports exactly the shown series, shading and ranges", () => {
    const spec: ChartSpec = {
      title: "Position <error>", unit: "m", n: 6, invalid: [[3, 4]], x: [1, 6], y: [0, 1],
      series: [
        { key: "a", label: "icp (server)", colour: "#2058c8", values: [0.1, 0.2, null, 0.3, 0.4, 0.5], show: true },
        { key: "b", label: "lum (sam)", colour: "#e67814", values: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5], show: false },
      ],
    };
    const svg = chartSvg(spec);
    expect(svg.match(/<g class="series"/g)?.length).toBe(1); // b is hidden
    expect(svg).toContain('data-key="a"');
    expect(svg.match(/<polyline/g)?.length).toBe(2); // the gap at scan 3 splits a
    expect(svg.match(/class="invalid"/g)?.length).toBe(1);
    expect(svg).toContain("Position &lt;error&gt;");
    expect(svg).toContain("icp (server)");
    expect(svg).not.toContain("lum (sam)");
    expect(maxShown(spec.series)).toBe(0.5);
    // a zoomed-in view leaves out the shading outside it
    expect(chartSvg({ ...spec, x: [5, 6] })).not.toContain('class="invalid"');
  });
});
