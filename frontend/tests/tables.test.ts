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

describe("the paper's Tables I and II", () => {
  it("are position (σ, e_max in m) and yaw (σθ, eθ,max in deg), printed apart", async () => {
    const { PAPER_TABLES } = await import("../src/tables");
    expect(PAPER_TABLES.map((t) => [t.roman, t.columns.map((c) => c.key)])).toEqual([
      ["I", ["rms_pos", "max_pos"]],
      ["II", ["rms_yaw_deg", "max_yaw_deg"]],
    ]);
    const [t1, t2] = PAPER_TABLES;
    expect(toCsv(rows, t1!.columns).split("\n").slice(0, 2)).toEqual(["rank,method,user,rms_pos,max_pos", '1,"slam_6d, metascan",ann,0.41,1.2']);
    const tex = toLatex(rows, "Yaw errors", t2!.columns, "tab:yaw-campus");
    expect(tex).toContain("\\begin{tabular}{lrr}");
    expect(tex).toContain("method & $\\sigma_\\theta$ [deg] & $e_{\\theta,max}$ [deg] \\\\");
    expect(tex).toContain("slam\\_6d, metascan & 0.80 & -- \\\\");
    expect(tex).toContain("\\label{tab:yaw-campus}");
    expect(tex).not.toContain("0.410");
  });
});
