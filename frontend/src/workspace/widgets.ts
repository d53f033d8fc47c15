// The workspace's controls: the toolbar over the timeline, the bar on the map (follow,
// scale, link to this view) and the map's legend.
import { h } from "../dom";
import { type Layout, showHelp } from "./layout";
import type { McArrays, ScanMcl } from "./load";

/** What the controls drive: the workspace controller, as far as they see it (no import of it,
 * so that the controller can build its controls without a cycle between the two files). */
export interface WorkspaceControls {
  readonly ui: Layout;
  readonly session: { undo(): void; redo(): void };
  scan: number;
  playing: number | null;
  follow: boolean;
  mcl: McArrays | null;
  firstMcl: ScanMcl | null;
  mclState: "ok" | "missing" | "loading" | "failed";
  togglePlay(): void;
  goto(scan: number): void;
  setStart(): void;
  setEnd(): void;
  label(l: "valid" | "invalid"): void;
  setFollow(on: boolean): void;
  setMetres(m: number): void;
  copyLink(): Promise<void> | void;
  predictedShown(): { magnification: number } | null;
  mclExpected(): boolean;
}

export function buildToolbar(ws: WorkspaceControls): { play: HTMLButtonElement; speed: HTMLSelectElement } {
  const speed = h("select", { "data-testid": "speed", title: "scans per second" },
    ...[1, 2, 5, 10, 20].map((v) => h("option", { value: String(v), ...(v === 5 ? { selected: true } : {}) }, `${v} scans/s`)));
  const play = h("button", { onclick: () => ws.togglePlay(), "data-testid": "play" }, "▶ play");
  speed.addEventListener("change", () => {
    if (ws.playing !== null) {
      ws.togglePlay();
      ws.togglePlay();
    }
  });
  ws.ui.toolbar.append(
    h("button", { onclick: () => ws.goto(ws.scan - 1), title: "←" }, "◀"),
    h("button", { onclick: () => ws.goto(ws.scan + 1), title: "→" }, "▶"),
    play,
    speed,
    h("span", { class: "muted" }, " | "),
    h("button", { onclick: () => ws.setStart() }, "[ start"),
    h("button", { onclick: () => ws.setEnd() }, "] end"),
    h("button", { onclick: () => ws.label("valid") }, "V valid"),
    h("button", { onclick: () => ws.label("invalid") }, "I invalid"),
    h("button", { onclick: () => ws.session.undo() }, "undo"),
    h("button", { onclick: () => ws.session.redo() }, "redo"),
    h("button", { onclick: () => showHelp() }, "?"),
  );
  return { play, speed };
}

export function buildMapBar(ws: WorkspaceControls): { follow: HTMLButtonElement; metres: HTMLInputElement; link: HTMLButtonElement } {
  const follow = h("button", { "data-testid": "follow", title: "keep the robot centred (F); panning the map stops it" }, "follow (F)");
  follow.addEventListener("click", () => ws.setFollow(!ws.follow));
  const metres = h("input", { type: "number", min: "5", max: "2000", step: "5", "data-testid": "follow-metres",
    title: "metres across the map when following (remembered)", style: "width:5em" });
  metres.addEventListener("change", () => ws.setMetres(Number(metres.value)));
  // A button, not a link: the address bar already is the link (kept current as you step).
  const link = h("button", { "data-testid": "copy-link", title: "copy a link to this scan and selection" }, "copy link");
  link.addEventListener("click", () => void ws.copyLink());
  ws.ui.mapBar.append(follow, h("label", {}, metres, " m"), link);
  return { follow, metres, link };
}

export function legendFor(ws: WorkspaceControls): HTMLElement[] {
  const particles = ws.mcl?.particles || ws.firstMcl?.particles;
  const predicted = ws.predictedShown();
  const out: HTMLElement[] = [
    h("div", {}, h("span", { style: "color:#28c83c" }, "●"), " on a wall ", h("span", { style: "color:#ffc828" }, "●"), " 0.5 m ",
      h("span", { style: "color:#ff1e28" }, "●"), " ≥ 1 m from a wall"),
    h("div", {}, h("span", { style: "color:#148246" }, "━"), " wall seen by this scan ", h("span", { style: "color:#78829a" }, "━"), " not seen"),
    h("div", {}, ws.mclExpected() ? "virtual 2D scan of the MCL run" : "wall slice (0.8–3 m) of the raw scan"),
    particles
      ? h("div", {}, h("span", { style: "color:#9650dc" }, "●"), " particles, 2σ ellipse")
      : h("div", { class: "muted" }, ws.mclState === "failed" ? "particles: not loaded (the request failed)"
        : ws.mclState === "loading" ? "particles: loading…" : "no particles (MCL arrays not on the server)"),
  ];
  if (predicted)
    out.push(h("div", { "data-testid": "legend-predicted" }, h("span", { style: "color:#e65a14" }, "━"),
      ` reference's predicted 2σ${predicted.magnification > 1 ? ` ×${predicted.magnification} (magnified)` : ""}`));
  return out;
}
