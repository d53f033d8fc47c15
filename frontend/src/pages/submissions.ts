// Upload a trajectory, follow its scoring job, see its scores; the leaderboard link.
import { ApiError, type User, get, getOrNull } from "../api";
import { h } from "../dom";
import { failureBox } from "../failures";
import { pageUrl } from "../urlstate";
import { COLUMNS, fmt, verdictText } from "../tables";

interface Submission {
  id: number;
  dataset: string;
  user: string;
  method: string;
  file_name: string;
  file_format: string;
  status: string;
  error: string | null;
  job_id: number | null;
  n_poses: number;
  created_at: string;
  score: { scores: Record<string, unknown> } | null;
}

interface Job {
  status: string;
  progress: number;
  message: string;
}

const FINAL = new Set(["scored", "failed", "rejected", "cancelled", "error"]);

async function upload(name: string, method: string, file: File): Promise<Submission> {
  const q = new URLSearchParams({ method, filename: file.name });
  const csrf = (await get<{ csrf_token: string | null }>("/api/auth/me")).csrf_token;
  const r = await fetch(`/api/datasets/${encodeURIComponent(name)}/submissions?${q}`, {
    method: "POST",
    body: file,
    headers: { "Content-Type": "application/octet-stream", ...(csrf ? { "X-CSRF-Token": csrf } : {}) },
    credentials: "same-origin",
  });
  const body = await r.json().catch(() => ({}));
  if (!r.ok) throw new ApiError(r.status, String(body.detail ?? r.statusText), body);
  return body as Submission;
}

export async function submissionsPage(root: HTMLElement, user: User, name: string): Promise<void> {
  const enc = encodeURIComponent(name);
  const file = h("input", { type: "file", name: "file", "data-testid": "upload-file" });
  const method = h("input", { name: "method", placeholder: "method name", value: "my-slam", "data-testid": "upload-method" });
  const msg = h("p", { role: "alert" });
  const list = h("div", { "data-testid": "submissions" });
  const form = h("form", { class: "card" }, h("h2", {}, `Submit a trajectory for ${name}`),
    h("p", { class: "muted" }, "TUM, KITTI, CSV, or a zip of 3DTK scanNNN.pose / .frames files; scored against the released mask."),
    h("div", { class: "toolbar", style: "padding:0" }, file, method, h("button", { class: "primary", type: "submit", "data-testid": "upload" }, "Upload")),
    msg);
  const canSubmit = ["submitter", "admin"].includes(user.role);
  if (!canSubmit) form.append(h("p", { class: "muted" }, `Your role (${user.role}) cannot submit; submitters and admins can.`));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    msg.className = "";
    const f = file.files?.[0];
    if (!f) {
      msg.textContent = "choose a file first";
      return;
    }
    try {
      const s = await upload(name, method.value, f);
      msg.textContent = `submission #${s.id} received (${s.file_format}, ${s.n_poses} poses); scoring…`;
      void refresh();
    } catch (x) {
      msg.className = "error";
      msg.textContent = x instanceof Error ? x.message : String(x);
    }
  });
  root.replaceChildren(form, h("div", { class: "card" }, h("h3", {}, "Submissions"), list,
    h("p", {}, h("a", { href: pageUrl("results", name) }, "Leaderboard and plots →"))));

  const refresh = async (): Promise<boolean> => {
    const subs = await getOrNull<Submission[]>(`/api/submissions?dataset=${enc}`);
    if (subs === null) {
      list.replaceChildren(h("p", { class: "muted" }, "The server has no submissions API."));
      return false;
    }
    const jobs = await Promise.all(subs.map((s) => (s.job_id && !FINAL.has(s.status) ? getOrNull<Job>(`/api/jobs/${s.job_id}`).catch(() => null) : null)));
    list.replaceChildren(
      subs.length
        ? h("table", {},
            h("tr", {}, ...["#", "method", "by", "file", "status", ...COLUMNS.slice(0, 4).map((c) => c.head),
              "reference σ (m)", "verdict (position / yaw)"].map((t) => h("th", {}, t))),
            ...subs.map((s, i) => {
              const j = jobs[i];
              return h("tr", { "data-submission": String(s.id) },
                h("td", {}, String(s.id)), h("td", {}, s.method), h("td", {}, s.user), h("td", {}, `${s.file_name} (${s.file_format})`),
                h("td", { class: "status" }, s.status, j ? ` · job ${j.status} ${Math.round(100 * j.progress)} %` : "", s.error ? h("div", { class: "error" }, s.error) : ""),
                ...COLUMNS.slice(0, 4).map((c) => h("td", { class: c.key }, fmt(s.score?.scores[c.key], c.digits))),
                // what the reference can tell: the score beside the reference's own predicted error
                h("td", { class: "reference_sigma_m" }, fmt(s.score?.scores.reference_sigma_m, 3)),
                h("td", { class: "verdict" }, s.score ? `${verdictText(s.score.scores.resolvable)} / ${verdictText(s.score.scores.resolvable_yaw)}` : ""));
            }))
        : h("p", { class: "muted" }, "no submissions yet"),
    );
    return subs.some((s) => !FINAL.has(s.status));
  };
  // A failed refresh shows as an error with a retry (not as "no submissions"); polling goes on.
  const attempt = async (): Promise<boolean> => {
    try {
      return await refresh();
    } catch (e) {
      list.replaceChildren(failureBox("the submissions", e, async () => { busy = await attempt(); }));
      return true;
    }
  };
  let busy = await attempt();
  const timer = window.setInterval(async () => {
    if (!busy) return;
    busy = await attempt();
  }, 2000);
  form.addEventListener("submit", () => {
    busy = true;
  });
  void timer;
}
