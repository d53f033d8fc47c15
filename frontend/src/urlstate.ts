// The workspace's place in the URL, so that a link opens the same view:
// ?page=workspace&ds=NAME&traj=ID&scan=N&sel=A-B (the older #scan=N is still read).
// The workspace rewrites it with replaceState as the supervisor steps (no history spam).

/** The link to a page (`?page=...&ds=...`), with an optional hash. */
export function pageUrl(page: string, ds?: string, hash = ""): string {
  const q = new URLSearchParams({ page, ...(ds ? { ds } : {}) });
  return `/?${q.toString()}${hash}`;
}

export interface WorkspaceState {
  ds: string;
  traj: number | null;
  scan: number | null;
  sel: [number, number] | null; // inclusive, first <= last
}

const positive = (s: string | null): number | null => {
  if (s === null || !/^\d+$/.test(s.trim())) return null;
  const v = Number(s);
  return v >= 1 ? v : null;
};

/** "30-40" (or "40-30", or "30–40" with an en dash) as [30, 40]; null when malformed. */
export function parseSel(s: string | null): [number, number] | null {
  const m = s === null ? null : /^\s*(\d+)\s*[-–]\s*(\d+)\s*$/.exec(s);
  if (!m) return null;
  const a = Number(m[1]);
  const b = Number(m[2]);
  if (a < 1 || b < 1) return null;
  return a <= b ? [a, b] : [b, a];
}

export function parseWorkspaceUrl(search: string, hash = ""): WorkspaceState {
  const q = new URLSearchParams(search);
  const legacy = /scan=(\d+)/.exec(hash);
  return {
    ds: q.get("ds") ?? "",
    traj: positive(q.get("traj")),
    scan: positive(q.get("scan")) ?? (legacy ? positive(legacy[1]!) : null),
    sel: parseSel(q.get("sel")),
  };
}

/** The query string (with "?") for a workspace state, keeping unrelated parameters of `search`. */
export function workspaceSearch(st: WorkspaceState, search = ""): string {
  const q = new URLSearchParams(search);
  q.set("page", "workspace");
  q.set("ds", st.ds);
  const put = (k: string, v: string | null) => (v === null ? q.delete(k) : q.set(k, v));
  put("traj", st.traj === null ? null : String(st.traj));
  put("scan", st.scan === null ? null : String(st.scan));
  put("sel", st.sel ? `${st.sel[0]}-${st.sel[1]}` : null);
  return `?${q.toString()}`;
}

/** A path-and-query link to a workspace state (origin-relative). */
export const workspaceLink = (st: WorkspaceState, search = ""): string => `/${workspaceSearch(st, search)}`;

/** Text split into plain parts and scan citations ("scan 35", "scans 30–40", "#35"): the
 * review comments turn the citations into links to that place. */
export type TextPart = string | { text: string; scan: number; sel: [number, number] | null };

const CITE = /\bscans?\s+(\d+)(?:\s*(?:[-–]|to)\s*(\d+))?/gi;

export function citeScans(text: string, nScans = Infinity): TextPart[] {
  const out: TextPart[] = [];
  let last = 0;
  for (const m of text.matchAll(CITE)) {
    const a = Number(m[1]);
    const b = m[2] === undefined ? null : Number(m[2]);
    if (a < 1 || a > nScans || (b !== null && (b < 1 || b > nScans))) continue;
    if (m.index! > last) out.push(text.slice(last, m.index));
    const sel: [number, number] | null = b === null ? null : a <= b ? [a, b] : [b, a];
    out.push({ text: m[0], scan: sel ? sel[0] : a, sel });
    last = m.index! + m[0].length;
  }
  if (last < text.length) out.push(text.slice(last));
  return out;
}

/** How a comment cites the current place: "scan 35: " or "scans 30–40: ". */
export const citation = (scan: number, sel: [number, number] | null): string =>
  sel && sel[0] !== sel[1] ? `scans ${sel[0]}–${sel[1]}: ` : `scan ${sel ? sel[0] : scan}: `;
