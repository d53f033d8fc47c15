import { describe, expect, it } from "vitest";
import { type AdminUser, checkNewUser, jobActions, jobSummary, patchFor, selfLockout } from "../src/admin";

const U = (id: number, username: string, role: string, active = true, submission_quota: number | null = null): AdminUser =>
  ({ id, username, role, active, submission_quota });
const users = [U(1, "root", "admin"), U(2, "ann", "supervisor"), U(3, "sam", "submitter", false, 5)];

describe("checkNewUser", () => {
  it("applies the server's username, role and password rules", () => {
    expect(checkNewUser({ username: "bob", role: "viewer", password: "" }, users)).toBeNull();
    expect(checkNewUser({ username: "bob.k@lab", role: "supervisor", password: "long enough" }, users)).toBeNull();
    expect(checkNewUser({ username: "-bob", role: "viewer", password: "" }, users)?.field).toBe("username");
    expect(checkNewUser({ username: "a b", role: "viewer", password: "" }, users)?.field).toBe("username");
    expect(checkNewUser({ username: "x".repeat(65), role: "viewer", password: "" }, users)?.field).toBe("username");
    expect(checkNewUser({ username: "ann", role: "viewer", password: "" }, users)?.message).toContain("exists");
    expect(checkNewUser({ username: "bob", role: "root", password: "" }, users)?.field).toBe("role");
    expect(checkNewUser({ username: "bob", role: "viewer", password: "short" }, users)?.field).toBe("password");
  });
});

describe("selfLockout", () => {
  it("stops an admin demoting or disabling themselves, and the last admin going", () => {
    expect(selfLockout({ id: 1 }, users[0]!, { role: "viewer" }, users)).toContain("own account");
    expect(selfLockout({ id: 1 }, users[0]!, { active: false }, users)).toContain("own account");
    expect(selfLockout({ id: 1 }, users[0]!, { password: "new secret" }, users)).toBeNull();
    const two = [...users, U(4, "ops", "admin")];
    expect(selfLockout({ id: 4 }, two[0]!, { role: "viewer" }, two)).toBeNull();
    const lastDisabledOther = [U(1, "root", "admin"), U(4, "ops", "admin", false)];
    expect(selfLockout({ id: 4 }, lastDisabledOther[0]!, { active: false }, lastDisabledOther)).toContain("last active admin");
    expect(selfLockout({ id: 1 }, users[1]!, { active: false, role: "viewer" }, users)).toBeNull();
  });
});

describe("patchFor", () => {
  it("sends only what changed", () => {
    const ann = users[1]!;
    expect(patchFor(ann, { role: "supervisor", active: true, quota: "", password: "" })).toEqual({});
    expect(patchFor(ann, { role: "viewer", active: false, quota: "7", password: "s3cret-long" }))
      .toEqual({ role: "viewer", active: false, submission_quota: 7, password: "s3cret-long" });
    expect(patchFor(users[2]!, { role: "submitter", active: false, quota: "5", password: "" })).toEqual({});
    expect(patchFor(ann, { role: "supervisor", active: true, quota: "-1", password: "" })).toEqual({});
  });
});

describe("jobs", () => {
  it("offers cancel for live jobs and retry for failed or cancelled ones", () => {
    expect(jobActions("queued")).toEqual(["cancel"]);
    expect(jobActions("running")).toEqual(["cancel"]);
    expect(jobActions("running", true)).toEqual([]);
    expect(jobActions("failed")).toEqual(["retry"]);
    expect(jobActions("cancelled")).toEqual(["retry"]);
    expect(jobActions("succeeded")).toEqual([]);
  });
  it("summarises statuses in a fixed order", () => {
    expect(jobSummary(["succeeded", "failed", "running", "succeeded", "odd"])).toBe("1 running, 1 failed, 2 succeeded, 1 odd");
    expect(jobSummary([])).toBe("no jobs");
  });
});
