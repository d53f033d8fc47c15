// The admin page's rules, apart from its DOM so they are unit-tested: what a new user
// must look like (the server's rules, checked before the round trip), which changes an
// admin may not make to their own account, which job actions apply.
export const ROLES = ["admin", "supervisor", "submitter", "viewer"] as const;
export type Role = (typeof ROLES)[number];
const USERNAME = /^[A-Za-z0-9][A-Za-z0-9._@-]{0,63}$/;
export const MIN_PASSWORD = 8;

export interface AdminUser {
  id: number;
  username: string;
  role: string;
  active: boolean;
  submission_quota: number | null;
}

export interface UserPatch {
  role?: string;
  active?: boolean;
  password?: string;
  submission_quota?: number;
}

/** The first problem with a new user (field and message), or null. */
export function checkNewUser(u: { username: string; role: string; password: string }, existing: AdminUser[]):
  { field: string; message: string } | null {
  const name = u.username.trim();
  if (!USERNAME.test(name))
    return { field: "username", message: "username: 1–64 letters, digits or ._@- , starting with a letter or digit" };
  if (existing.some((x) => x.username === name)) return { field: "username", message: `username: ${name} exists already` };
  if (!(ROLES as readonly string[]).includes(u.role)) return { field: "role", message: `role: one of ${ROLES.join(", ")}` };
  if (u.password !== "" && u.password.length < MIN_PASSWORD)
    return { field: "password", message: `password: at least ${MIN_PASSWORD} characters (or none: API tokens only)` };
  return null;
}

/** Why `me` may not apply `patch` to `target` (locking oneself out), or null. The server
 * would let an admin do it; the last admin then has no way back in but the CLI. */
export function selfLockout(me: { id: number }, target: AdminUser, patch: UserPatch, users: AdminUser[]): string | null {
  const demotes = patch.role !== undefined && patch.role !== "admin" && target.role === "admin";
  const disables = patch.active === false && target.active;
  if (target.id === me.id && (demotes || disables)) return "you cannot demote or disable your own account here";
  const admins = users.filter((u) => u.role === "admin" && u.active);
  if ((demotes || disables) && admins.length === 1 && admins[0]!.id === target.id) return "the last active admin must stay";
  return null;
}

/** Only the fields that change. */
export function patchFor(target: AdminUser, edit: { role: string; active: boolean; quota: string; password: string }): UserPatch {
  const p: UserPatch = {};
  if (edit.role !== target.role) p.role = edit.role;
  if (edit.active !== target.active) p.active = edit.active;
  const q = edit.quota.trim();
  if (q !== "" && Number(q) !== target.submission_quota && Number.isInteger(Number(q)) && Number(q) >= 0) p.submission_quota = Number(q);
  if (edit.password !== "") p.password = edit.password;
  return p;
}

export type JobAction = "cancel" | "retry";
export function jobActions(status: string, cancelRequested = false): JobAction[] {
  if ((status === "queued" || status === "running") && !cancelRequested) return ["cancel"];
  if (status === "failed" || status === "cancelled") return ["retry"];
  return [];
}

/** "3 running, 1 failed" in a fixed order, for the jobs heading. */
export function jobSummary(statuses: string[]): string {
  const order = ["running", "queued", "failed", "cancelled", "succeeded"];
  const count = new Map<string, number>();
  for (const s of statuses) count.set(s, (count.get(s) ?? 0) + 1);
  const keys = [...order.filter((k) => count.has(k)), ...[...count.keys()].filter((k) => !order.includes(k)).sort()];
  return keys.map((k) => `${count.get(k)} ${k}`).join(", ") || "no jobs";
}
