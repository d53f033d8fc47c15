// Resolving a 409: my edit was based on version `base`, the server has moved on to
// `theirs` (I edited in another tab, or undid there). Three choices: keep mine (overwrite),
// take theirs (drop my edit), or merge per scan: where I changed a scan's label relative to
// the base, mine wins, everywhere else theirs.
import { type Label, type ScanRange, toVector } from "./ranges";

function commentAt(ranges: ScanRange[], scan: number): string {
  for (const r of ranges) if (r.first <= scan && scan <= r.last) return r.comment;
  return "";
}

/** Canonical ranges from per-scan labels (1 valid, -1 invalid, 0 none) and a comment per scan. */
export function fromVector(v: Int8Array, comment: (scan: number) => string): ScanRange[] {
  const out: ScanRange[] = [];
  for (let i = 0; i < v.length; i++) {
    const x = v[i]!;
    if (x === 0) continue;
    const scan = i + 1;
    const label: Label = x > 0 ? "valid" : "invalid";
    const c = comment(scan);
    const prev = out[out.length - 1];
    if (prev && prev.last === scan - 1 && prev.label === label && prev.comment === c) prev.last = scan;
    else out.push({ first: scan, last: scan, label, comment: c });
  }
  return out;
}

export function mergeThreeWay(base: ScanRange[], mine: ScanRange[], theirs: ScanRange[], n: number): ScanRange[] {
  const b = toVector(base, n);
  const m = toVector(mine, n);
  const t = toVector(theirs, n);
  const out = new Int8Array(n);
  const mineWins = new Uint8Array(n);
  for (let i = 0; i < n; i++) {
    const changed = m[i] !== b[i] || commentAt(mine, i + 1) !== commentAt(base, i + 1);
    mineWins[i] = changed ? 1 : 0;
    out[i] = changed ? m[i]! : t[i]!;
  }
  return fromVector(out, (scan) => (mineWins[scan - 1] ? commentAt(mine, scan) : commentAt(theirs, scan)));
}
