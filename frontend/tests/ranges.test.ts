import { describe, expect, it } from "vitest";
import { applyRange, clearRange, labelAt, setComment, toVector, type ScanRange } from "../src/ranges";
import { History } from "../src/history";
import { actionFor, clampScan } from "../src/keys";
import { dragRange, scanAt, xOf } from "../src/timeline";

const r = (first: number, last: number, label: "valid" | "invalid" = "valid", comment = ""): ScanRange => ({
  first,
  last,
  label,
  comment,
});

describe("ranges", () => {
  it("paints the paper's mask: an invalid stretch splits a valid range", () => {
    let rs = applyRange([], r(1, 924));
    rs = applyRange(rs, r(198, 241, "invalid"));
    expect(rs).toEqual([r(1, 197), r(198, 241, "invalid"), r(242, 924)]);
    expect(labelAt(rs, 197)).toBe("valid");
    expect(labelAt(rs, 198)).toBe("invalid");
    expect(labelAt(rs, 1000)).toBeNull();
  });

  it("merges touching and overlapping ranges of the same label and comment", () => {
    let rs = applyRange([], r(1, 10));
    rs = applyRange(rs, r(11, 20));
    expect(rs).toEqual([r(1, 20)]);
    rs = applyRange(rs, r(15, 30));
    expect(rs).toEqual([r(1, 30)]);
    rs = applyRange(rs, r(31, 40, "valid", "other comment"));
    expect(rs.length).toBe(2);
  });

  it("accepts reversed ends and relabels a covered part", () => {
    let rs = applyRange([], r(50, 10, "invalid"));
    expect(rs).toEqual([r(10, 50, "invalid")]);
    rs = applyRange(rs, r(20, 30, "valid"));
    expect(rs).toEqual([r(10, 19, "invalid"), r(20, 30), r(31, 50, "invalid")]);
  });

  it("clears a range, splitting what straddles it", () => {
    const rs = clearRange([r(1, 100)], 40, 60);
    expect(rs).toEqual([r(1, 39), r(61, 100)]);
    expect(clearRange(rs, 1, 100)).toEqual([]);
  });

  it("sets a comment on the range under a scan", () => {
    const rs = setComment([r(1, 10, "invalid")], 5, "open area");
    expect(rs).toEqual([r(1, 10, "invalid", "open area")]);
  });

  it("turns ranges into a per-scan vector", () => {
    expect(Array.from(toVector([r(2, 3), r(5, 5, "invalid")], 6))).toEqual([0, 1, 1, 0, -1, 0]);
  });
});

describe("history", () => {
  it("undoes and redoes, and drops the redo branch on a new edit", () => {
    const h = new History<ScanRange[]>([]);
    h.push(applyRange(h.value, r(1, 10)));
    h.push(applyRange(h.value, r(5, 6, "invalid")));
    expect(h.value.length).toBe(3);
    expect(h.undo()).toEqual([r(1, 10)]);
    expect(h.undo()).toEqual([]);
    expect(h.canUndo).toBe(false);
    expect(h.undo()).toEqual([]);
    expect(h.redo()).toEqual([r(1, 10)]);
    h.push(applyRange(h.value, r(20, 30)));
    expect(h.canRedo).toBe(false);
    expect(h.redo()).toEqual([r(1, 10), r(20, 30)]);
  });
});

describe("keyboard", () => {
  it("maps the documented shortcuts", () => {
    expect(actionFor({ key: "ArrowRight" })).toEqual({ kind: "step", delta: 1 });
    expect(actionFor({ key: "ArrowLeft", shiftKey: true })).toEqual({ kind: "step", delta: -10 });
    expect(actionFor({ key: "Home" })).toEqual({ kind: "home" });
    expect(actionFor({ key: "End" })).toEqual({ kind: "end" });
    expect(actionFor({ key: "[" })).toEqual({ kind: "setStart" });
    expect(actionFor({ key: "]" })).toEqual({ kind: "setEnd" });
    expect(actionFor({ key: "I" })).toEqual({ kind: "label", label: "invalid" });
    expect(actionFor({ key: "v" })).toEqual({ kind: "label", label: "valid" });
    expect(actionFor({ key: " " })).toEqual({ kind: "playPause" });
    expect(actionFor({ key: "z", ctrlKey: true })).toEqual({ kind: "undo" });
    expect(actionFor({ key: "Z", ctrlKey: true, shiftKey: true })).toEqual({ kind: "redo" });
    expect(actionFor({ key: "?" })).toEqual({ kind: "help" });
    expect(actionFor({ key: "q" })).toBeNull();
    expect(actionFor({ key: "v", altKey: true })).toBeNull();
  });

  it("clamps scan numbers", () => {
    expect(clampScan(0, 924)).toBe(1);
    expect(clampScan(1000, 924)).toBe(924);
  });
});

describe("timeline", () => {
  const axis = { nScans: 100, width: 1000 };
  it("maps pixels to scans and back", () => {
    expect(scanAt(axis, 0)).toBe(1);
    expect(scanAt(axis, 9.99)).toBe(1);
    expect(scanAt(axis, 10)).toBe(2);
    expect(scanAt(axis, 5000)).toBe(100);
    expect(xOf(axis, 2)).toBe(10);
  });
  it("selects a range by dragging either way", () => {
    expect(dragRange(axis, 500, 100)).toEqual([11, 51]);
  });
});
