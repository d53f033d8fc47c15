import { describe, expect, it } from "vitest";
import { type Annotation, ApiError, type ServerRange } from "../src/api";
import { applyRange } from "../src/ranges";
import { AnnotationSession, type SessionApi } from "../src/session";

// An in-memory server with the real API's optimistic-lock rule.
function fakeServer() {
  let row: Annotation | null = null;
  const calls: string[] = [];
  const api: SessionApi = {
    async create(ranges: ServerRange[]) {
      calls.push("create");
      row = { id: 1, trajectory_id: 4, user_id: 1, username: "ann", state: "draft", version: 1, ranges,
        review_comment: "", updated_at: "" };
      return { ...row };
    },
    async update(_id, version, ranges) {
      calls.push(`update@${version}`);
      if (!row || row.version !== version) throw new ApiError(409, "changed meanwhile", { current: { ...row! } });
      row = { ...row, version: version + 1, ranges, state: "draft" };
      return { ...row };
    },
    async transition(_id, action, version) {
      calls.push(`${action}@${version}`);
      if (!row || row.version !== version) throw new ApiError(409, "changed", { current: { ...row! } });
      row = { ...row, version: version + 1, state: action === "submit" ? "submitted" : "draft" };
      return { ...row };
    },
  };
  return { api, calls, get row() { return row; }, set row(r) { row = r; } };
}

const inv = (first: number, last: number) => ({ first, last, label: "invalid" as const, comment: "" });

describe("AnnotationSession", () => {
  it("creates on the first edit, then updates with the version it saw", async () => {
    const srv = fakeServer();
    const s = new AnnotationSession(srv.api, null, 50);
    s.edit((r) => applyRange(r, inv(5, 9)));
    await s.flush();
    s.edit((r) => applyRange(r, inv(20, 22)));
    await s.flush();
    expect(srv.calls).toEqual(["create", "update@1"]);
    expect(srv.row!.ranges.map((r) => [r.first, r.last])).toEqual([[5, 9], [20, 22]]);
  });

  it("saves undo and redo as edits", async () => {
    const srv = fakeServer();
    const s = new AnnotationSession(srv.api, null, 50);
    s.edit((r) => applyRange(r, inv(5, 9)));
    await s.flush();
    expect(s.undo()).toBe(true);
    await s.flush();
    expect(srv.row!.ranges).toEqual([]);
    expect(s.redo()).toBe(true);
    await s.flush();
    expect(srv.row!.ranges.length).toBe(1);
  });

  it("stops on a 409, reports the server's state and merges on request", async () => {
    const srv = fakeServer();
    const s = new AnnotationSession(srv.api, null, 50);
    s.edit((r) => applyRange(r, { first: 1, last: 50, label: "valid", comment: "" }));
    await s.flush();
    // Another tab of the same supervisor marks 30..35 invalid.
    srv.row = { ...srv.row!, version: 2, ranges: applyRange(srv.row!.ranges as never, inv(30, 35)) };
    let seen: Annotation | null = null;
    s.onConflict = (a) => (seen = a);
    s.edit((r) => applyRange(r, inv(5, 9)));
    await s.flush();
    expect(seen).not.toBeNull();
    expect(s.conflict?.version).toBe(2);
    expect(s.edit((r) => r)).toBe(false); // locked until resolved
    await s.resolve("merge");
    expect(s.conflict).toBeNull();
    expect(srv.row!.version).toBe(3);
    expect(srv.row!.ranges.filter((r) => r.label === "invalid").map((r) => [r.first, r.last])).toEqual([
      [5, 9],
      [30, 35],
    ]);
  });

  it("drops my edit when I take theirs", async () => {
    const srv = fakeServer();
    const s = new AnnotationSession(srv.api, null, 50);
    s.edit((r) => applyRange(r, inv(1, 2)));
    await s.flush();
    srv.row = { ...srv.row!, version: 5, ranges: [inv(40, 41)] };
    s.edit((r) => applyRange(r, inv(10, 12)));
    await s.flush();
    await s.resolve("theirs");
    expect(s.ranges.map((r) => [r.first, r.last])).toEqual([[40, 41]]);
    expect(s.pending).toBe(false);
  });

  it("locks editing after submit", async () => {
    const srv = fakeServer();
    const s = new AnnotationSession(srv.api, null, 50);
    s.edit((r) => applyRange(r, inv(1, 2)));
    await s.transition("submit");
    expect(srv.row!.state).toBe("submitted");
    expect(s.editable).toBe(false);
    expect(s.edit((r) => applyRange(r, inv(3, 4)))).toBe(false);
  });
});

describe("a new annotation", () => {
  it("merges a create conflict against the blank it started from", async () => {
    const srv = fakeServer();
    const blank = [{ first: 1, last: 50, label: "valid" as const, comment: "" }];
    const other = new AnnotationSession(srv.api, null, 50, blank);
    other.edit((r) => applyRange(r, inv(40, 45)));
    await other.flush();
    // This window never saw the annotation the other window created.
    const api = { ...srv.api, create: async () => { throw new ApiError(409, "exists", { current: { ...srv.row! } }); } };
    const s = new AnnotationSession(api, null, 50, blank);
    s.edit((r) => applyRange(r, inv(3, 4)));
    await s.flush();
    expect(s.conflict).not.toBeNull();
    await s.resolve("merge");
    expect(srv.row!.ranges.filter((r) => r.label === "invalid").map((r) => [r.first, r.last])).toEqual([
      [3, 4],
      [40, 45],
    ]);
  });
});

describe("saving state", () => {
  it("is not left pending by a flush with nothing to save (e.g. before submit)", async () => {
    const srv = fakeServer();
    const s = new AnnotationSession(srv.api, null, 50);
    s.edit((r) => applyRange(r, inv(1, 2)));
    await s.transition("submit");
    await s.transition("reopen");
    expect(s.pending).toBe(false);
    s.edit((r) => applyRange(r, inv(5, 6)));
    await s.flush();
    expect(srv.row!.ranges.length).toBe(2);
    expect(s.pending).toBe(false);
  });
});
