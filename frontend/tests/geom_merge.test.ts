import { describe, expect, it } from "vitest";
import {
  SegmentIndex,
  covarianceEllipse,
  odometryDisagreement,
  particleSpread,
  poseAt,
  posesFrom7,
  rangesWhere,
  sliceScan,
  transformPoints,
} from "../src/geom";
import { fromVector, mergeThreeWay } from "../src/merge";
import { type ScanRange, toVector } from "../src/ranges";
import { parseArray } from "../src/api";

const r = (first: number, last: number, label: "valid" | "invalid", comment = ""): ScanRange => ({
  first,
  last,
  label,
  comment,
});

describe("SegmentIndex", () => {
  const idx = new SegmentIndex(new Float32Array([0, 0, 10, 0, 10, 0, 10, 10]), 2, 3);
  it("measures the distance to the nearest segment", () => {
    expect(idx.distance(5, 1)).toBeCloseTo(1, 5);
    expect(idx.distance(11, 5)).toBeCloseTo(1, 5);
    expect(idx.distance(-1, 0)).toBeCloseTo(1, 5);
  });
  it("caps at maxDist far from any wall", () => {
    expect(idx.distance(5, 5)).toBe(2);
    expect(idx.distance(-50, -50)).toBe(2);
    expect(idx.distance(500, 500)).toBe(2);
  });
});

describe("poses", () => {
  const p = posesFrom7([0, 0, 0, 0, 0, 0, 3.0, 1, 2, 0, 0, 0, 0, -3.0], 2);
  it("interpolates yaw across the wrap the short way", () => {
    const [x, y, yaw] = poseAt(p, 0.5);
    expect(x).toBeCloseTo(1);
    expect(y).toBeCloseTo(0);
    expect(Math.abs(yaw)).toBeGreaterThan(3.0);
  });
  it("clamps outside the time span", () => {
    expect(poseAt(p, -5)[0]).toBe(0);
    expect(poseAt(p, 5)[0]).toBe(2);
  });
  it("transforms robot-frame points", () => {
    const out = transformPoints(new Float32Array([1, 0]), 1, 1, Math.PI / 2);
    expect(out[0]).toBeCloseTo(1);
    expect(out[1]).toBeCloseTo(2);
  });
  it("finds no disagreement when the reference follows the odometry, and a jump when it does not", () => {
    const odo = posesFrom7([0, 0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 2, 2, 0, 0, 0, 0, 0], 3);
    const ref = posesFrom7([0, 5, 5, 0, 0, 0, 0, 1, 6, 5, 0, 0, 0, 0, 2, 7, 8, 0, 0, 0, 0], 3);
    const d = odometryDisagreement(ref, odo);
    expect(d[1]).toBeCloseTo(0);
    expect(d[2]).toBeCloseTo(3);
    expect(rangesWhere(d, (v) => v > 1)).toEqual([[3, 3]]);
  });
});

describe("ellipse and spread", () => {
  it("gives axes of nSigma standard deviations along the eigenvectors", () => {
    const e = covarianceEllipse(0, 0, 4, 0, 1, 1, 4);
    expect(e[0]![0]).toBeCloseTo(2);
    expect(e[1]![1]).toBeCloseTo(1);
  });
  it("computes the weighted mean and covariance of particles", () => {
    const [mx, my, sxx, sxy, syy] = particleSpread([0, 0, 0, 2, 0, 0], [0.5, 0.5]);
    expect([mx, my, sxx, sxy, syy]).toEqual([1, 0, 1, 0, 0]);
  });
});

describe("sliceScan", () => {
  it("keeps the wall band and thins duplicates", () => {
    const pts = new Float32Array([1, 0, 0.1, 1, 0, 1.5, 1.01, 0.01, 1.6, 5, 5, 2, 5, 5, 9]);
    const s = sliceScan(pts, 0.8, 3, 0.25);
    expect(Array.from(s)).toEqual([1, 0, 5, 5]);
  });
});

describe("parseArray", () => {
  it("reads shape and dtype from the headers", () => {
    const a = parseArray(new Float64Array([1, 2, 3, 4, 5, 6]).buffer, "3,2", "float64");
    expect(a.shape).toEqual([3, 2]);
    expect(a.data[5]).toBe(6);
  });
  it("turns int64 offsets into plain numbers", () => {
    const a = parseArray(new BigInt64Array([0n, 5n, 9n]).buffer, "3", "int64");
    expect(Array.from(a.data)).toEqual([0, 5, 9]);
  });
  it("rejects dtypes it cannot show", () => {
    expect(() => parseArray(new ArrayBuffer(8), "1", "complex128")).toThrow(/complex128/);
  });
});

describe("merge after a 409", () => {
  const n = 20;
  it("round-trips ranges through per-scan vectors", () => {
    const rs = [r(1, 4, "valid"), r(5, 9, "invalid", "trees"), r(12, 20, "valid")];
    expect(fromVector(toVector(rs, n), (s) => (s >= 5 && s <= 9 ? "trees" : ""))).toEqual(rs);
  });
  it("keeps my changed scans and their changes elsewhere", () => {
    const base = [r(1, 20, "valid")];
    const mine = [r(1, 4, "valid"), r(5, 8, "invalid", "mine"), r(9, 20, "valid")];
    const theirs = [r(1, 14, "valid"), r(15, 18, "invalid", "theirs"), r(19, 20, "valid")];
    expect(mergeThreeWay(base, mine, theirs, n)).toEqual([
      r(1, 4, "valid"),
      r(5, 8, "invalid", "mine"),
      r(9, 14, "valid"),
      r(15, 18, "invalid", "theirs"),
      r(19, 20, "valid"),
    ]);
  });
  it("lets mine win where both changed the same scans", () => {
    const base = [r(1, 20, "valid")];
    const mine = [r(1, 9, "valid"), r(10, 20, "invalid")];
    const theirs = [r(1, 12, "invalid"), r(13, 20, "valid")];
    expect(mergeThreeWay(base, mine, theirs, n)).toEqual([r(1, 20, "invalid")]);
  });
});

describe("walls seen by a scan", () => {
  it("keeps the segments some point lies within the distance of", async () => {
    const { SegmentIndex: Idx } = await import("../src/geom");
    const idx = new Idx(new Float32Array([0, 0, 10, 0, 10, 0, 10, 10, 0, 5, 0, 10]), 2, 3);
    expect(idx.nearest(5, 0.1, 0.3)).toBe(0);
    expect(idx.nearest(5, 1, 0.3)).toBe(-1);
    const seen = idx.seenBy(new Float32Array([5, 0.1, 9.9, 5, 5, 5]), 0.3);
    expect(Array.from(seen)).toEqual([0, 0, 10, 0, 10, 0, 10, 10]);
    expect(idx.seenBy(new Float32Array(0)).length).toBe(0);
  });
});
