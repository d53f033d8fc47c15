// The supervision workspace's keyboard shortcuts, as data, so the help overlay and the
// handler can never disagree.

export type Action =
  | { kind: "step"; delta: number }
  | { kind: "home" }
  | { kind: "end" }
  | { kind: "setStart" }
  | { kind: "setEnd" }
  | { kind: "label"; label: "valid" | "invalid" }
  | { kind: "playPause" }
  | { kind: "undo" }
  | { kind: "redo" }
  | { kind: "help" }
  | { kind: "follow" };

export interface KeyLike {
  key: string;
  shiftKey?: boolean;
  ctrlKey?: boolean;
  metaKey?: boolean;
  altKey?: boolean;
}

export const SHORTCUTS: { keys: string; what: string }[] = [
  { keys: "← / →", what: "previous / next scan" },
  { keys: "Shift+← / Shift+→", what: "ten scans back / forward" },
  { keys: "Home / End", what: "first / last scan" },
  { keys: "[ / ]", what: "range start / end at the current scan" },
  { keys: "V / I", what: "label the range valid / invalid" },
  { keys: "Space", what: "play / pause" },
  { keys: "Ctrl+Z / Ctrl+Shift+Z", what: "undo / redo" },
  { keys: "F", what: "follow the robot again (after panning the map)" },
  { keys: "?", what: "this list" },
];

export function actionFor(e: KeyLike): Action | null {
  const mod = !!(e.ctrlKey || e.metaKey);
  if (e.altKey) return null;
  if (mod) {
    const k = e.key.toLowerCase();
    if (k === "z") return e.shiftKey ? { kind: "redo" } : { kind: "undo" };
    if (k === "y") return { kind: "redo" };
    return null;
  }
  switch (e.key) {
    case "ArrowRight":
      return { kind: "step", delta: e.shiftKey ? 10 : 1 };
    case "ArrowLeft":
      return { kind: "step", delta: e.shiftKey ? -10 : -1 };
    case "Home":
      return { kind: "home" };
    case "End":
      return { kind: "end" };
    case "[":
      return { kind: "setStart" };
    case "]":
      return { kind: "setEnd" };
    case "v":
    case "V":
      return { kind: "label", label: "valid" };
    case "i":
    case "I":
      return { kind: "label", label: "invalid" };
    case " ":
      return { kind: "playPause" };
    case "?":
      return { kind: "help" };
    case "f":
    case "F":
      return { kind: "follow" };
    default:
      return null;
  }
}

export function clampScan(scan: number, nScans: number): number {
  return Math.min(Math.max(1, Math.round(scan)), Math.max(1, nScans));
}
