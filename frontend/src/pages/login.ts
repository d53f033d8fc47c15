import { ApiError, login } from "../api";
import { h } from "../dom";

export function loginPage(root: HTMLElement, done: () => void): void {
  const user = h("input", { name: "username", autocomplete: "username", required: true });
  const pass = h("input", { name: "password", type: "password", autocomplete: "current-password", required: true });
  const err = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { class: "card login" },
    h("h2", {}, "refpath — log in"),
    h("label", {}, "User ", user),
    h("label", {}, "Password ", pass),
    err,
    h("button", { class: "primary", type: "submit" }, "Log in"),
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    err.textContent = "";
    try {
      await login(user.value, pass.value);
      done();
    } catch (x) {
      err.textContent = x instanceof ApiError ? x.message : String(x);
    }
  });
  root.replaceChildren(form);
  user.focus();
}
