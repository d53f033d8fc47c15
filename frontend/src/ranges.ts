// Labelled scan ranges as a supervisor paints them on the timeline.
// Scan numbers are 1-based and ranges inclusive, as in the paper ([198, 241]).
// Painting a range overwrites what it covers: existing ranges are split, and
// neighbours with the same label and comment are merged, so the list stays canonical
// (sorted, disjoint, no two touching ranges that could be one).

export type Label = "valid" | "invalid";

export interface ScanRange {
  first: number;
  last: number;
  label: Label;
  comment: string;
}

export function normalise(a: number, b: number): [number, number] {
  return a <= b ? [a, b] : [b, a];
}

function sameKind(a: ScanRange, b: ScanRange): boolean {
  return a.label === b.label && a.comment === b.comment;
}

function canonical(ranges: ScanRange[]): ScanRange[] {
  const sorted = ranges.filter((r) => r.first <= r.last).sort((a, b) => a.first - b.first);
  const out: ScanRange[] = [];
  for (const r of sorted) {
    const prev = out[out.length - 1];
    if (prev && sameKind(prev, r) && r.first <= prev.last + 1) {
      prev.last = Math.max(prev.last, r.last);
    } else {
      out.push({ ...r });
    }
  }
  return out;
}

/** Remove scans first..last from every range, splitting ranges that straddle it. */
export function clearRange(ranges: ScanRange[], first: number, last: number): ScanRange[] {
  [first, last] = normalise(first, last);
  const out: ScanRange[] = [];
  for (const r of ranges) {
    if (r.last < first || r.first > last) {
      out.push({ ...r });
      continue;
    }
    if (r.first < first) out.push({ ...r, last: first - 1 });
    if (r.last > last) out.push({ ...r, first: last + 1 });
  }
  return canonical(out);
}

/** Paint a labelled range over the existing ones. */
export function applyRange(ranges: ScanRange[], range: ScanRange): ScanRange[] {
  const [first, last] = normalise(range.first, range.last);
  return canonical([...clearRange(ranges, first, last), { ...range, first, last }]);
}

/** Change the comment of the range that contains `scan` (no-op outside any range). */
export function setComment(ranges: ScanRange[], scan: number, comment: string): ScanRange[] {
  return canonical(ranges.map((r) => (r.first <= scan && scan <= r.last ? { ...r, comment } : { ...r })));
}

export function labelAt(ranges: ScanRange[], scan: number): Label | null {
  for (const r of ranges) if (r.first <= scan && scan <= r.last) return r.label;
  return null;
}

/** Per-scan labels for scans 1..n: 1 valid, -1 invalid, 0 unlabelled. */
export function toVector(ranges: ScanRange[], n: number): Int8Array {
  const v = new Int8Array(n);
  for (const r of ranges) {
    const lo = Math.max(1, r.first);
    const hi = Math.min(n, r.last);
    for (let s = lo; s <= hi; s++) v[s - 1] = r.label === "valid" ? 1 : -1;
  }
  return v;
}

export function sameRanges(a: ScanRange[], b: ScanRange[]): boolean {
  return JSON.stringify(canonical(a)) === JSON.stringify(canonical(b));
}
