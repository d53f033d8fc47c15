// The workspace's frame: map (with its status, legend and the follow / link bar) and the
// timeline with its toolbar on the left, the side panel (scrolling on its own) on the right;
// the whole page fits the window, so nothing of the timeline is below the fold.
import { h } from "../dom";
import { SHORTCUTS } from "../keys";

export interface Layout {
  map: HTMLDivElement;
  status: HTMLElement;
  statusError: HTMLElement;
  legend: HTMLElement;
  mapBar: HTMLElement;
  side: HTMLElement;
  bottom: HTMLElement;
  toolbar: HTMLElement;
}

export function buildLayout(root: HTMLElement): Layout {
  const map = h("div", { class: "map", "data-testid": "map" });
  const status = h("div", { class: "status", "data-testid": "scan-status" });
  const statusError = h("div", { class: "status-error" });
  const legend = h("div", { class: "legend", "data-testid": "legend" });
  const mapBar = h("div", { class: "mapbar" });
  map.append(status, statusError, legend, mapBar);
  const side = h("div", { class: "side", "data-testid": "side" });
  const toolbar = h("div", { class: "toolbar" });
  const bottom = h("div", { class: "bottom" }, toolbar);
  root.replaceChildren(h("div", { class: "ws" }, h("div", { class: "left" }, map, bottom), side));
  return { map, status, statusError, legend, mapBar, side, bottom, toolbar };
}

export function showHelp(): void {
  const o = h("div", { class: "overlay", "data-testid": "help", onclick: () => o.remove() },
    h("div", { class: "card" }, h("h3", {}, "Keyboard shortcuts"),
      h("table", {}, ...SHORTCUTS.map((s) => h("tr", {}, h("td", {}, h("span", { class: "kbd" }, s.keys)), h("td", {}, s.what)))),
      h("p", { class: "muted" }, "Drag on the timeline to select a range; click a track's name to fold it. A new annotation starts with every scan valid."),
      h("button", {}, "Close")));
  document.body.append(o);
}

/** Copy text to the clipboard; where the browser refuses (no permission, not a secure
 * context), show it selected for Ctrl+C. */
export async function copyText(text: string): Promise<boolean> {
  try {
    await navigator.clipboard.writeText(text);
    return true;
  } catch {
    const input = h("input", { value: text, style: "width:100%", "data-testid": "link-text", readonly: true });
    const o: HTMLElement = h("div", { class: "overlay", onclick: (e: Event) => e.target === o && o.remove() },
      h("div", { class: "card" }, h("h3", {}, "Link to this view"), input, h("p", { class: "muted" }, "Ctrl+C to copy"),
        h("button", { onclick: () => o.remove() }, "Close")));
    document.body.append(o);
    input.select();
    return false;
  }
}
