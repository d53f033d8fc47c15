// A failed request shown as what it is: an error with a retry, never as "no data"
// (a 404 is "not there"; a 5xx or a dropped connection is a failure that may pass).
import { ApiError } from "./api";
import { h } from "./dom";

/** One line saying how the request failed, for the banner. */
export function failureText(e: unknown): string {
  if (e instanceof ApiError) {
    if (e.status === 0) return e.message;
    if (e.status >= 500) return `the server failed (${e.status}): ${e.message}`;
    return `${e.status}: ${e.message}`;
  }
  return e instanceof Error ? e.message : String(e);
}

/** A banner "could not load <what>: <why>" with a Retry button; while `retry` runs the
 * button is disabled, and if it throws the banner says so again (the caller usually
 * re-renders with the outcome). */
export function failureBox(what: string, error: unknown, retry: () => Promise<unknown> | void): HTMLElement {
  const why = h("span", { "data-testid": "load-error-text" }, `Could not load ${what}: ${failureText(error)}. `);
  const btn = h("button", { "data-testid": "retry" }, "Retry");
  btn.addEventListener("click", async () => {
    btn.disabled = true;
    btn.textContent = "retrying…";
    try {
      await retry();
    } catch (e) {
      why.textContent = `Could not load ${what}: ${failureText(e)}. `;
    } finally {
      btn.disabled = false;
      btn.textContent = "Retry";
    }
  });
  return h("div", { class: "banner error", role: "alert", "data-testid": "load-error", "data-what": what }, why, btn);
}
