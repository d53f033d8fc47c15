import { describe, expect, it } from "vitest";
import { citation, citeScans, pageUrl, parseSel, parseWorkspaceUrl, workspaceLink, workspaceSearch } from "../src/urlstate";

describe("the workspace's URL state", () => {
  it("reads dataset, run, scan and selection", () => {
    expect(parseWorkspaceUrl("?page=workspace&ds=campus-mini&traj=3&scan=35&sel=30-40")).toEqual({
      ds: "campus-mini", traj: 3, scan: 35, sel: [30, 40],
    });
  });

  it("still reads the older #scan= and prefers the query", () => {
    expect(parseWorkspaceUrl("?page=workspace&ds=a", "#scan=12").scan).toBe(12);
    expect(parseWorkspaceUrl("?page=workspace&ds=a&scan=7", "#scan=12").scan).toBe(7);
  });

  it("ignores malformed values instead of guessing", () => {
    const s = parseWorkspaceUrl("?ds=a&scan=-3&traj=x&sel=5");
    expect(s).toEqual({ ds: "a", traj: null, scan: null, sel: null });
    expect(parseWorkspaceUrl("?ds=a&scan=0").scan).toBeNull();
    expect(parseSel("40-30")).toEqual([30, 40]);
    expect(parseSel("30–40")).toEqual([30, 40]);
    expect(parseSel("0-4")).toBeNull();
    expect(parseSel("3-")).toBeNull();
  });

  it("writes the state back, keeping other parameters, and round-trips", () => {
    const st = { ds: "campus mini", traj: 9, scan: 36, sel: [30, 40] as [number, number] };
    const search = workspaceSearch(st, "?page=workspace&ds=old&debug=1&sel=1-2");
    const q = new URLSearchParams(search);
    expect(q.get("debug")).toBe("1");
    expect(q.get("sel")).toBe("30-40");
    expect(parseWorkspaceUrl(search)).toEqual(st);
    const cleared = workspaceSearch({ ...st, sel: null, traj: null }, search);
    expect(new URLSearchParams(cleared).has("sel")).toBe(false);
    expect(new URLSearchParams(cleared).has("traj")).toBe(false);
    expect(workspaceLink(st)).toBe("/?page=workspace&ds=campus+mini&traj=9&scan=36&sel=30-40");
  });
});

describe("scan citations in comments", () => {
  it("finds single scans and ranges", () => {
    const parts = citeScans("off at scan 35, and scans 50–60 too; Scans 9 to 7.");
    expect(parts).toEqual([
      "off at ", { text: "scan 35", scan: 35, sel: null }, ", and ",
      { text: "scans 50–60", scan: 50, sel: [50, 60] }, " too; ", { text: "Scans 9 to 7", scan: 7, sel: [7, 9] }, ".",
    ]);
  });

  it("leaves numbers outside the dataset as text", () => {
    expect(citeScans("scan 500 is past the end", 120)).toEqual(["scan 500 is past the end"]);
    expect(citeScans("no citation here")).toEqual(["no citation here"]);
  });

  it("cites the current place the way the parser reads it", () => {
    expect(citation(35, null)).toBe("scan 35: ");
    expect(citation(35, [30, 40])).toBe("scans 30–40: ");
    expect(citation(35, [30, 30])).toBe("scan 30: ");
    const [c] = citeScans(citation(35, [30, 40]) + "lost");
    expect(c).toEqual({ text: "scans 30–40", scan: 30, sel: [30, 40] });
  });
});

describe("page links", () => {
  it("name the page and the dataset, and escape them", () => {
    expect(pageUrl("datasets")).toBe("/?page=datasets");
    expect(pageUrl("results", "campus mini&x")).toBe("/?page=results&ds=campus+mini%26x");
    expect(pageUrl("workspace", "c", "#scan=3")).toBe("/?page=workspace&ds=c#scan=3");
  });
});
