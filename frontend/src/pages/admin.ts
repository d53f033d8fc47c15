// Administration: users (add, role, disable, quota, password), my API tokens, the jobs
// (cancel, retry) and the mask releases of each dataset (release the consensus of the
// approved annotations). Only the admin API's answers are shown: nothing is cached.
import { ApiError, type Dataset, type TrajectoryInfo, type User, get, post, request } from "../api";
import { h, toast } from "../dom";
import { type AdminUser, ROLES, checkNewUser, jobActions, jobSummary, patchFor, selfLockout } from "../admin";

interface Token { id: number; name: string; prefix: string; created_at: string; last_used_at: string | null; revoked_at: string | null }
interface Job { id: number; kind: string; status: string; progress: number; message: string; dataset_id: number | null; user_id: number | null; created_at: string; error: string | null; cancel_requested?: boolean }
interface Mask { id: number; version: number; trajectory_id: number | null; ranges: number[][]; n_scans: number; quorum: number; note: string; created_at: string }

const msg = (e: unknown) => (e instanceof Error ? e.message : String(e));
const when = (s: string | null) => (s ? s.replace("T", " ").slice(0, 19) : "—");

export async function adminPage(root: HTMLElement, user: User): Promise<void> {
  if (user.role !== "admin") {
    root.replaceChildren(h("div", { class: "card" }, h("p", { class: "error" }, `Administration is for admins; you are ${user.role}.`)));
    return;
  }
  const users = h("div", { class: "card", "data-testid": "admin-users" });
  const tokens = h("div", { class: "card", "data-testid": "admin-tokens" });
  const jobs = h("div", { class: "card", "data-testid": "admin-jobs" });
  const masks = h("div", { class: "card", "data-testid": "admin-masks" });
  root.replaceChildren(users, tokens, jobs, masks);
  await Promise.all([renderUsers(users, user), renderTokens(tokens), renderJobs(jobs), renderMasks(masks)]);
}

async function renderUsers(box: HTMLElement, me: User): Promise<void> {
  const list = await get<AdminUser[]>("/api/admin/users");
  const again = () => void renderUsers(box, me).catch((e) => toast(msg(e), 6000));
  const rows = list.map((u) => {
    const role = h("select", {}, ...ROLES.map((r) => h("option", { value: r, ...(r === u.role ? { selected: true } : {}) }, r)));
    const active = h("input", { type: "checkbox", ...(u.active ? { checked: true } : {}) });
    const quota = h("input", { type: "number", min: "0", style: "width:6em", placeholder: "default", value: u.submission_quota === null ? "" : String(u.submission_quota) });
    const password = h("input", { type: "password", placeholder: "new password", autocomplete: "new-password", style: "width:10em" });
    const save = h("button", {
      onclick: async () => {
        const patch = patchFor(u, { role: role.value, active: active.checked, quota: quota.value, password: password.value });
        if (!Object.keys(patch).length) return toast("nothing changed");
        const why = selfLockout(me, u, patch, list);
        if (why) {
          toast(why, 5000);
          return again(); // show the account as it still is
        }
        try {
          await request("PATCH", `/api/admin/users/${encodeURIComponent(u.username)}`, patch);
          toast(`${u.username}: saved`);
          again();
        } catch (e) {
          toast(msg(e), 6000);
        }
      },
    }, "Save");
    return h("tr", { "data-user": u.username }, h("td", {}, u.username), h("td", {}, role),
      h("td", {}, h("label", {}, active, u.active ? " active" : " disabled")), h("td", {}, quota), h("td", {}, password), h("td", {}, save));
  });
  const name = h("input", { name: "new-username", placeholder: "username" });
  const role = h("select", { name: "new-role" }, ...ROLES.map((r) => h("option", { value: r, ...(r === "viewer" ? { selected: true } : {}) }, r)));
  const password = h("input", { name: "new-password", type: "password", placeholder: "password (empty: tokens only)", autocomplete: "new-password" });
  const err = h("div", { class: "error", "data-testid": "new-user-error" });
  const add = h("form", {
    class: "toolbar",
    onsubmit: async (e: Event) => {
      e.preventDefault();
      const nu = { username: name.value.trim(), role: role.value, password: password.value };
      const bad = checkNewUser(nu, list);
      if (bad) return void (err.textContent = bad.message);
      try {
        await post("/api/admin/users", { ...nu, password: nu.password || null });
        toast(`added ${nu.username} (${nu.role})`);
        again();
      } catch (e) {
        err.textContent = msg(e);
      }
    },
  }, name, role, password, h("button", { type: "submit", class: "primary" }, "Add user"));
  box.replaceChildren(h("h2", {}, "Users"),
    h("table", {}, h("tr", {}, ...["user", "role", "", "submission quota", "password", ""].map((t) => h("th", {}, t))), ...rows),
    h("h3", {}, "Add a user"), add, err);
}

async function renderTokens(box: HTMLElement): Promise<void> {
  const list = await get<Token[]>("/api/auth/tokens");
  const again = () => void renderTokens(box).catch((e) => toast(msg(e), 6000));
  const name = h("input", { placeholder: "token name (e.g. laptop script)" });
  box.replaceChildren(h("h2", {}, "My API tokens"),
    list.length
      ? h("table", {}, h("tr", {}, ...["name", "prefix", "created", "last used", ""].map((t) => h("th", {}, t))),
          ...list.map((t) => h("tr", {}, h("td", {}, t.name), h("td", { class: "kbd" }, t.prefix), h("td", {}, when(t.created_at)), h("td", {}, when(t.last_used_at)),
            h("td", {}, t.revoked_at ? `revoked ${when(t.revoked_at)}` : h("button", {
              onclick: async () => {
                try {
                  await request("DELETE", `/api/auth/tokens/${t.id}`);
                  again();
                } catch (e) { toast(msg(e), 6000); }
              },
            }, "Revoke")))))
      : h("p", { class: "muted" }, "No tokens."),
    h("div", { class: "toolbar" }, name, h("button", {
      onclick: async () => {
        try {
          const t = await post<Token & { token: string }>("/api/auth/tokens", { name: name.value.trim() || "token" });
          await renderTokens(box);
          box.append(h("div", { class: "banner info", "data-testid": "new-token" }, "New token (shown only now): ", h("code", {}, t.token)));
        } catch (e) { toast(msg(e), 6000); }
      },
    }, "New token")));
}

async function renderJobs(box: HTMLElement): Promise<void> {
  let list: Job[];
  try {
    list = await get<Job[]>("/api/jobs?limit=50");
  } catch (e) {
    box.replaceChildren(h("h2", {}, "Jobs"), h("p", { class: "muted" }, `jobs: ${msg(e)}`));
    return;
  }
  const again = () => void renderJobs(box).catch((e) => toast(msg(e), 6000));
  box.replaceChildren(h("h2", {}, `Jobs (${jobSummary(list.map((j) => j.status))})`),
    list.length
      ? h("table", {}, h("tr", {}, ...["#", "kind", "status", "progress", "message", "created", ""].map((t) => h("th", {}, t))),
          ...list.map((j) => h("tr", { "data-job": String(j.id) }, h("td", {}, String(j.id)), h("td", {}, j.kind), h("td", {}, j.status),
            h("td", {}, h("span", { class: "progress" }, h("div", { style: `width:${Math.round(100 * j.progress)}%` }))),
            h("td", { class: "muted" }, j.error ? j.error.split("\n")[0]!.slice(0, 120) : j.message), h("td", {}, when(j.created_at)),
            h("td", {}, ...jobActions(j.status, j.cancel_requested).map((a) => h("button", {
              onclick: async () => {
                try {
                  await post(`/api/jobs/${j.id}/${a}`);
                  again();
                } catch (e) { toast(msg(e), 6000); }
              },
            }, a === "cancel" ? "Cancel" : "Retry"))))))
      : h("p", { class: "muted" }, "No jobs."),
    h("button", { onclick: again }, "Refresh"));
}

async function renderMasks(box: HTMLElement): Promise<void> {
  const datasets = await get<Dataset[]>("/api/datasets");
  const sections = await Promise.all(datasets.map(async (d) => {
    const enc = encodeURIComponent(d.name);
    const [ms, trajs] = await Promise.all([get<Mask[]>(`/api/datasets/${enc}/masks`), get<TrajectoryInfo[]>(`/api/datasets/${enc}/trajectories`)]);
    const refs = trajs.filter((t) => t.kind === "reference");
    const pick = h("select", {}, ...refs.map((t) => h("option", { value: String(t.id) }, `#${t.id} ${t.method || t.kind}`)));
    const note = h("input", { placeholder: "note (e.g. after review round 1)", style: "width:18em" });
    const release = h("button", {
      "data-testid": `release-${d.name}`, ...(refs.length ? {} : { disabled: true }),
      onclick: async () => {
        try {
          const m = await post<Mask>(`/api/datasets/${enc}/masks`, { trajectory_id: Number(pick.value), note: note.value });
          toast(`${d.name}: released mask version ${m.version}`, 5000);
          await renderMasks(box);
        } catch (e) {
          toast(e instanceof ApiError && e.status === 409 ? `${d.name}: ${e.message}` : msg(e), 6000);
        }
      },
    }, "Release the consensus of approved annotations");
    return h("div", { "data-masks": d.name }, h("h3", {}, d.name),
      ms.length
        ? h("table", {}, h("tr", {}, ...["version", "run", "valid ranges", "quorum", "note", "released"].map((t) => h("th", {}, t))),
            ...ms.map((m) => h("tr", {}, h("td", {}, `v${m.version}`), h("td", {}, m.trajectory_id === null ? "—" : `#${m.trajectory_id}`),
              h("td", {}, `${m.ranges.length} (${m.ranges.reduce((s, r) => s + r[1]! - r[0]! + 1, 0)} of ${m.n_scans} scans)`),
              h("td", {}, String(m.quorum)), h("td", {}, m.note), h("td", {}, when(m.created_at)))))
        : h("p", { class: "muted" }, "No mask released yet."),
      refs.length ? h("div", { class: "toolbar" }, pick, note, release) : h("p", { class: "muted" }, "No reference run to release a mask for."));
  }));
  box.replaceChildren(h("h2", {}, "Mask releases"), ...(sections.length ? sections : [h("p", { class: "muted" }, "No datasets.")]));
}
