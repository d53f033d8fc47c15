// Entry: a page per `?page=` (datasets, workspace, results, submissions, admin), the scan in the
// hash (#scan=198) so deep links survive reloads; login first when there is no session.
import "./style.css";
import { type User, logout, me } from "./api";
import { h } from "./dom";
import { failureBox } from "./failures";
import { pageUrl } from "./urlstate";
import { loginPage } from "./pages/login";
import { datasetsPage } from "./pages/datasets";
import { workspacePage } from "./pages/workspace";
import { resultsPage } from "./pages/results";
import { submissionsPage } from "./pages/submissions";
import { adminPage } from "./pages/admin";

function header(user: User, ds: string | null): HTMLElement {
  return h(
    "header",
    { class: "top" },
    h("strong", {}, "refpath"),
    h("a", { href: pageUrl("datasets") }, "Datasets"),
    ds ? h("a", { href: pageUrl("workspace", ds) }, `Workspace: ${ds}`) : null,
    ds ? h("a", { href: pageUrl("results", ds) }, "Results") : null,
    ds ? h("a", { href: pageUrl("submissions", ds) }, "Submissions") : null,
    user.role === "admin" ? h("a", { href: pageUrl("admin"), "data-testid": "admin-link" }, "Admin") : null,
    h("span", { class: "grow" }),
    h("span", { "data-testid": "whoami" }, `${user.username} (${user.role})`),
    h("button", {
      onclick: async () => {
        await logout();
        location.href = "/";
      },
    }, "Log out"),
  );
}

async function start(): Promise<void> {
  const root = document.getElementById("app")!;
  const user = await me();
  if (!user) {
    loginPage(root, () => location.reload());
    return;
  }
  const q = new URLSearchParams(location.search);
  const page = q.get("page") ?? "datasets";
  const ds = q.get("ds");
  const body = h("main");
  root.replaceChildren(header(user, ds), body);
  try {
    if (page === "workspace" && ds) {
      document.body.classList.add("fill"); // the workspace fits the window; its panels scroll
      await workspacePage(body, user, ds);
    } else if (page === "results" && ds) await resultsPage(body, user, ds);
    else if (page === "submissions" && ds) await submissionsPage(body, user, ds);
    else if (page === "admin") await adminPage(body, user);
    else await datasetsPage(body, user);
  } catch (e) {
    // A failed load is an error with a retry, not an empty page.
    body.replaceChildren(h("div", { style: "padding:14px" }, failureBox(`the ${page} page`, e, () => start())));
  }
}

start().catch((e) => {
  document.getElementById("app")!.replaceChildren(h("main", {}, failureBox("refpath (your session)", e, () => start())));
});
