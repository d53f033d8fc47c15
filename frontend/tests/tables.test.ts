import { describe, expect, it } from "vitest";
import { fmt, toCsv, toLatex } from "../src/tables";

const rows = [
  { rank: 1, method: "slam_6d, metascan", user: "ann", scores: { rms_pos: 0.41, max_pos: 1.2, rms_yaw_deg: 0.8, n: 880 } },
  { rank: 2, method: "odo_gyro", user: "bob", scores: { rms_pos: 3.5 } },
];

describe("score tables", () => {
  it("writes CSV with quoted cells and empty missing values", () => {
    const csv = toCsv(rows).split("\n");
    expect(csv[0]).toBe("rank,method,user,rms_pos,max_pos,rms_yaw_deg,max_yaw_deg,coverage,n");
    expect(csv[1]).toBe('1,"slam_6d, metascan",ann,0.41,1.2,0.8,,,880');
    expect(csv[2]).toBe("2,odo_gyro,bob,3.5,,,,,");
  });
  it("writes a LaTeX tabular with escaped names", () => {
    const tex = toLatex([{ rank: 1, method: "slam_6d", user: "", scores: { rms_pos: 0.41 } }], "Errors on campus");
    expect(tex).toContain("slam\\_6d & 0.410 & -- &");
    expect(tex).toContain("\\caption{Errors on campus}");
  });
  it("formats missing numbers as a dash", () => {
    expect(fmt(undefined, 2)).toBe("–");
    expect(fmt(NaN, 2)).toBe("–");
    expect(fmt(1.23456, 2)).toBe("1.23");
  });
});
