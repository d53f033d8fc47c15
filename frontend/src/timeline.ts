// Timeline geometry: scan index <-> pixel, and drag-to-select.
import { clampScan } from "./keys";
import { normalise } from "./ranges";

export interface Axis {
  nScans: number;
  width: number; // pixels
  left?: number; // pixel offset of scan 1's left edge
}

/** The scan under pixel x (1-based, clamped to 1..nScans). */
export function scanAt(axis: Axis, x: number): number {
  const w = axis.width / axis.nScans;
  return clampScan(Math.floor((x - (axis.left ?? 0)) / w) + 1, axis.nScans);
}

/** Left pixel edge of a scan. */
export function xOf(axis: Axis, scan: number): number {
  return (axis.left ?? 0) + ((scan - 1) * axis.width) / axis.nScans;
}

/** The inclusive range a drag from x0 to x1 selects. */
export function dragRange(axis: Axis, x0: number, x1: number): [number, number] {
  return normalise(scanAt(axis, x0), scanAt(axis, x1));
}
