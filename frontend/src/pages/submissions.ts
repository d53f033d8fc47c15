import type { User } from "../api";
import { h } from "../dom";
export async function submissionsPage(root: HTMLElement, _u: User, ds: string): Promise<void> {
  root.replaceChildren(h("div", { class: "card" }, h("h2", {}, `Submissions: ${ds}`), h("p", { class: "muted" }, "loading…")));
}
