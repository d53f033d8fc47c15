// The 3D view of the selection: viser runs on the server's loopback interface; the app
// starts it and forwards /viewer3d/{id}/ (page and websocket) for this session only.
import { type TrajectoryInfo, post } from "../api";
import { h, toast } from "../dom";
import type { PathSpec } from "../mapview";
import { type ViewerInfo, viewerRequest } from "../viewer3d";

export async function openViewer(ref: TrajectoryInfo | null, range: [number, number], paths: PathSpec[]): Promise<void> {
  if (!ref) return toast("no reference run: nothing to place the scans with");
  const body = viewerRequest(ref.id, range, paths.filter((p) => p.visible).map((p) => p.id));
  // Opened now, inside the click, so popup blockers let it through; pointed at the viewer once it runs.
  const win = window.open("about:blank", "_blank");
  const status = h("p", { "data-testid": "viewer3d-status" }, "starting the 3D viewer…");
  const o: HTMLElement = h("div", { class: "overlay", "data-testid": "viewer3d", onclick: (e: Event) => e.target === o && o.remove() },
    h("div", { class: "card" }, h("h3", {}, `3D view of scans ${range[0]}–${range[1]}`), status,
      h("p", { class: "muted" }, "Scans coloured by class: ground brown, walls blue, other green; trajectories as lines."),
      h("button", { onclick: () => o.remove() }, "Close")));
  document.body.append(o);
  try {
    const v = await post<ViewerInfo>("/api/viewers", body);
    status.replaceChildren(`${v.reused ? "running" : "started"}: ${v.n_points.toLocaleString()} points. `,
      h("a", { href: v.url, target: "_blank", rel: "noopener", "data-testid": "viewer3d-link" }, "Open the 3D view"),
      " (stops after 10 min unused)");
    if (win) win.location.href = v.url;
  } catch (e) {
    win?.close();
    status.textContent = `could not start the 3D view: ${e instanceof Error ? e.message : String(e)}`;
  }
}
