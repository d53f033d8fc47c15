// Datasets and, when the server has the jobs API, the live status of their runs.
import { type Dataset, type User, get, getOrNull } from "../api";
import { h } from "../dom";
import { failureText } from "../failures";
import { pageUrl } from "../urlstate";

interface Job {
  id: number;
  kind: string;
  status: string;
  progress: number;
  message: string;
  dataset_id: number | null;
}

export async function datasetsPage(root: HTMLElement, _user: User): Promise<void> {
  const datasets = await get<Dataset[]>("/api/datasets");
  const rows = datasets.map((d) =>
    h(
      "tr",
      { "data-dataset": d.name },
      h("td", {}, h("a", { href: pageUrl("workspace", d.name) }, d.name)),
      h("td", {}, String(d.n_scans)),
      h("td", {}, d.hidden ? "hidden" : ""),
      h("td", {}, ((d.manifest.sensors as string[] | undefined) ?? []).join(", ")),
      h("td", { class: "jobs" }, ""),
      h("td", {}, h("a", { href: pageUrl("results", d.name) }, "results"), " · ",
        h("a", { href: pageUrl("submissions", d.name) }, "submissions")),
    ),
  );
  const jobsNote = h("p", { class: "muted" });
  root.replaceChildren(
    h("div", { class: "card" }, h("h2", {}, "Datasets"),
      datasets.length
        ? h("table", {}, h("tr", {}, ...["name", "scans", "", "sensors", "jobs", ""].map((t) => h("th", {}, t))), ...rows)
        : h("p", { class: "muted" }, "No datasets on the server yet (refpath import / simulate, then sync)."),
      jobsNote),
  );
  const poll = async () => {
    let jobs: Job[] | null;
    try {
      jobs = await getOrNull<Job[]>("/api/jobs");
    } catch (e) {
      // a failed poll is said as such and retried at the next tick, not shown as "no jobs"
      jobsNote.className = "error";
      jobsNote.textContent = `Job status: could not load (${failureText(e)}); trying again…`;
      return true;
    }
    jobsNote.className = "muted";
    if (jobs === null) {
      jobsNote.textContent = "Job status: the server has no jobs API yet.";
      return false;
    }
    jobsNote.textContent = "";
    for (const d of datasets) {
      const cell = root.querySelector(`tr[data-dataset="${CSS.escape(d.name)}"] td.jobs`);
      if (!cell) continue;
      const mine = jobs.filter((j) => j.dataset_id === d.id).slice(-3);
      cell.replaceChildren(
        ...mine.map((j) =>
          h("div", {}, `${j.kind} #${j.id} ${j.status} `,
            h("span", { class: "progress" }, h("div", { style: `width:${Math.round(100 * j.progress)}%` })),
            j.message ? h("span", { class: "muted" }, ` ${j.message}`) : null),
        ),
      );
    }
    return true;
  };
  if (await poll()) {
    const t = window.setInterval(() => void poll().then((more) => more || window.clearInterval(t)), 2000);
  }
}
