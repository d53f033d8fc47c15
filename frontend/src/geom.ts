// Planar geometry for the map view: poses, the distance of scan points to the nearest
// map wall (a bucket grid over the segments, so a 400-point scan costs well under 1 ms),
// covariance ellipses, and a virtual-2D-scan stand-in cut from a raw 3D scan.

export interface Poses2D {
  n: number;
  t: Float64Array;
  x: Float64Array;
  y: Float64Array;
  yaw: Float64Array;
}

/** Rows of t x y z roll pitch yaw (the server's poses arrays) -> planar poses. */
export function posesFrom7(data: ArrayLike<number>, rows: number): Poses2D {
  const p: Poses2D = {
    n: rows,
    t: new Float64Array(rows),
    x: new Float64Array(rows),
    y: new Float64Array(rows),
    yaw: new Float64Array(rows),
  };
  for (let i = 0; i < rows; i++) {
    p.t[i] = data[i * 7] as number;
    p.x[i] = data[i * 7 + 1] as number;
    p.y[i] = data[i * 7 + 2] as number;
    p.yaw[i] = data[i * 7 + 6] as number;
  }
  return p;
}

export function wrapAngle(a: number): number {
  return Math.atan2(Math.sin(a), Math.cos(a));
}

/** Pose at time `time` by linear interpolation (yaw along the short way); clamped at the ends. */
export function poseAt(p: Poses2D, time: number): [number, number, number] {
  const { t } = p;
  if (p.n === 0) return [NaN, NaN, NaN];
  if (time <= t[0]!) return [p.x[0]!, p.y[0]!, p.yaw[0]!];
  const last = p.n - 1;
  if (time >= t[last]!) return [p.x[last]!, p.y[last]!, p.yaw[last]!];
  let lo = 0;
  let hi = last;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (t[mid]! <= time) lo = mid;
    else hi = mid;
  }
  const f = (time - t[lo]!) / (t[hi]! - t[lo]! || 1);
  return [
    p.x[lo]! + f * (p.x[hi]! - p.x[lo]!),
    p.y[lo]! + f * (p.y[hi]! - p.y[lo]!),
    p.yaw[lo]! + f * wrapAngle(p.yaw[hi]! - p.yaw[lo]!),
  ];
}

/** Robot-frame 2D points (x0 y0 x1 y1 ...) placed at pose (x, y, yaw). */
export function transformPoints(pts: Float32Array, x: number, y: number, yaw: number, out?: Float32Array): Float32Array {
  const o = out ?? new Float32Array(pts.length);
  const c = Math.cos(yaw);
  const s = Math.sin(yaw);
  for (let i = 0; i < pts.length; i += 2) {
    const px = pts[i]!;
    const py = pts[i + 1]!;
    o[i] = x + c * px - s * py;
    o[i + 1] = y + s * px + c * py;
  }
  return o;
}

function pointSegDist2(px: number, py: number, x1: number, y1: number, x2: number, y2: number): number {
  const dx = x2 - x1;
  const dy = y2 - y1;
  const l2 = dx * dx + dy * dy;
  let u = l2 > 0 ? ((px - x1) * dx + (py - y1) * dy) / l2 : 0;
  u = u < 0 ? 0 : u > 1 ? 1 : u;
  const ex = x1 + u * dx - px;
  const ey = y1 + u * dy - py;
  return ex * ex + ey * ey;
}

/** Nearest-wall distances up to `maxDist` (beyond: maxDist), from a bucket grid of segments. */
export class SegmentIndex {
  private readonly cells = new Map<number, number[]>();
  readonly minX: number;
  readonly minY: number;
  private readonly nx: number;

  constructor(
    private readonly seg: ArrayLike<number>, // S*4: x1 y1 x2 y2
    readonly maxDist = 2,
    private readonly cell = 4,
  ) {
    let minX = Infinity;
    let minY = Infinity;
    let maxX = -Infinity;
    for (let i = 0; i < seg.length; i += 2) {
      minX = Math.min(minX, seg[i]!);
      maxX = Math.max(maxX, seg[i]!);
      minY = Math.min(minY, seg[i + 1]!);
    }
    this.minX = (isFinite(minX) ? minX : 0) - maxDist;
    this.minY = (isFinite(minY) ? minY : 0) - maxDist;
    this.nx = Math.max(1, Math.ceil((maxX - this.minX + maxDist) / cell) + 1);
    // Register every segment in each cell its maxDist-inflated bounding box touches.
    for (let s = 0; s * 4 < seg.length; s++) {
      const x1 = seg[s * 4]!;
      const y1 = seg[s * 4 + 1]!;
      const x2 = seg[s * 4 + 2]!;
      const y2 = seg[s * 4 + 3]!;
      const c0 = this.col(Math.min(x1, x2) - maxDist);
      const c1 = this.col(Math.max(x1, x2) + maxDist);
      const r0 = this.row(Math.min(y1, y2) - maxDist);
      const r1 = this.row(Math.max(y1, y2) + maxDist);
      for (let r = r0; r <= r1; r++)
        for (let c = c0; c <= c1; c++) {
          const k = r * this.nx + c;
          let list = this.cells.get(k);
          if (!list) this.cells.set(k, (list = []));
          list.push(s);
        }
    }
  }

  private col(x: number): number {
    return Math.max(0, Math.min(this.nx - 1, Math.floor((x - this.minX) / this.cell)));
  }

  private row(y: number): number {
    return Math.max(0, Math.floor((y - this.minY) / this.cell));
  }

  distance(px: number, py: number): number {
    if (px < this.minX || py < this.minY) return this.maxDist;
    const list = this.cells.get(this.row(py) * this.nx + this.col(px));
    let best = this.maxDist * this.maxDist;
    if (list)
      for (const s of list) {
        const d = pointSegDist2(px, py, this.seg[s * 4]!, this.seg[s * 4 + 1]!, this.seg[s * 4 + 2]!, this.seg[s * 4 + 3]!);
        if (d < best) best = d;
      }
    return Math.sqrt(best);
  }

  /** The segment nearest to (px, py) if it is within `within` metres (<= maxDist), else -1. */
  nearest(px: number, py: number, within: number): number {
    if (px < this.minX || py < this.minY) return -1;
    const list = this.cells.get(this.row(py) * this.nx + this.col(px));
    let best = within * within;
    let found = -1;
    if (list)
      for (const s of list) {
        const d = pointSegDist2(px, py, this.seg[s * 4]!, this.seg[s * 4 + 1]!, this.seg[s * 4 + 2]!, this.seg[s * 4 + 3]!);
        if (d <= best) {
          best = d;
          found = s;
        }
      }
    return found;
  }

  /** The segments (x1 y1 x2 y2 ...) that some point of `pts` (x y ...) lies within `within` of:
   * the walls the current scan sees. */
  seenBy(pts: ArrayLike<number>, within = 0.3): Float32Array {
    const seen = new Set<number>();
    for (let k = 0; k + 1 < pts.length; k += 2) {
      const s = this.nearest(pts[k]!, pts[k + 1]!, within);
      if (s >= 0) seen.add(s);
    }
    const out = new Float32Array(seen.size * 4);
    let j = 0;
    for (const s of seen) {
      for (let c = 0; c < 4; c++) out[j * 4 + c] = this.seg[s * 4 + c]!;
      j++;
    }
    return out;
  }
}

/** Distance -> RGB: on the wall green, half a metre yellow, beyond `far` red. */
export function distanceColour(d: number, far = 1.0): [number, number, number] {
  const f = Math.max(0, Math.min(1, d / far));
  if (f < 0.5) return [Math.round(40 + 2 * f * 215), 200, 60];
  return [255, Math.round(200 - (f - 0.5) * 2 * 170), 40];
}

/** Points of the ellipse of a 2x2 covariance [sxx, sxy, syy] at `nSigma`, around (cx, cy). */
export function covarianceEllipse(
  cx: number,
  cy: number,
  sxx: number,
  sxy: number,
  syy: number,
  nSigma = 2,
  steps = 48,
): [number, number][] {
  const tr = sxx + syy;
  const det = sxx * syy - sxy * sxy;
  const disc = Math.sqrt(Math.max(0, (tr * tr) / 4 - det));
  const l1 = Math.max(0, tr / 2 + disc);
  const l2 = Math.max(0, tr / 2 - disc);
  const theta = 0.5 * Math.atan2(2 * sxy, sxx - syy);
  const a = nSigma * Math.sqrt(l1);
  const b = nSigma * Math.sqrt(l2);
  const c = Math.cos(theta);
  const s = Math.sin(theta);
  const out: [number, number][] = [];
  for (let i = 0; i <= steps; i++) {
    const phi = (2 * Math.PI * i) / steps;
    const ex = a * Math.cos(phi);
    const ey = b * Math.sin(phi);
    out.push([cx + c * ex - s * ey, cy + s * ex + c * ey]);
  }
  return out;
}

/** Weighted mean and covariance of particles (x y yaw rows) -> [mx, my, sxx, sxy, syy]. */
export function particleSpread(p: ArrayLike<number>, w: ArrayLike<number> | null, stride = 3): number[] {
  const n = Math.floor(p.length / stride);
  let sw = 0;
  let mx = 0;
  let my = 0;
  for (let i = 0; i < n; i++) {
    const wi = w ? w[i]! : 1;
    sw += wi;
    mx += wi * p[i * stride]!;
    my += wi * p[i * stride + 1]!;
  }
  if (sw <= 0) return [NaN, NaN, NaN, NaN, NaN];
  mx /= sw;
  my /= sw;
  let sxx = 0;
  let sxy = 0;
  let syy = 0;
  for (let i = 0; i < n; i++) {
    const wi = (w ? w[i]! : 1) / sw;
    const dx = p[i * stride]! - mx;
    const dy = p[i * stride + 1]! - my;
    sxx += wi * dx * dx;
    sxy += wi * dx * dy;
    syy += wi * dy * dy;
  }
  return [mx, my, sxx, sxy, syy];
}

/**
 * A stand-in for the MCL's virtual 2D scan when the server does not expose it: the
 * points of a raw 3D scan (robot frame, x y z rows) in a height band (walls, above the
 * ground and most clutter), projected and thinned to one point per `cell`.
 */
export function sliceScan(pts: Float32Array, zMin = 0.8, zMax = 3.0, cell = 0.25, maxPoints = 600): Float32Array {
  const seen = new Set<number>();
  const out: number[] = [];
  for (let i = 0; i + 2 < pts.length; i += 3) {
    const z = pts[i + 2]!;
    if (z < zMin || z > zMax) continue;
    const x = pts[i]!;
    const y = pts[i + 1]!;
    const k = Math.round(x / cell) * 100003 + Math.round(y / cell);
    if (seen.has(k)) continue;
    seen.add(k);
    out.push(x, y);
  }
  if (out.length / 2 <= maxPoints) return new Float32Array(out);
  // Even subsampling keeps the outline (deterministic, unlike a random pick).
  const step = out.length / 2 / maxPoints;
  const res = new Float32Array(maxPoints * 2);
  for (let j = 0; j < maxPoints; j++) {
    const i = Math.floor(j * step);
    res[2 * j] = out[2 * i]!;
    res[2 * j + 1] = out[2 * i + 1]!;
  }
  return res;
}

/**
 * Per-scan disagreement between the reference path's increments and the odometry's over
 * the same time span (metres): a jump of the localisation shows up as a spike. Entry 0 is 0.
 */
export function odometryDisagreement(ref: Poses2D, odo: Poses2D): Float64Array {
  const out = new Float64Array(ref.n);
  let prevOdo = poseAt(odo, ref.t[0] ?? 0);
  for (let i = 1; i < ref.n; i++) {
    const cur = poseAt(odo, ref.t[i]!);
    // Increment in the previous pose's frame, for both paths.
    const inc = (x0: number, y0: number, a0: number, x1: number, y1: number): [number, number] => {
      const c = Math.cos(a0);
      const s = Math.sin(a0);
      const dx = x1 - x0;
      const dy = y1 - y0;
      return [c * dx + s * dy, -s * dx + c * dy];
    };
    const [rx, ry] = inc(ref.x[i - 1]!, ref.y[i - 1]!, ref.yaw[i - 1]!, ref.x[i]!, ref.y[i]!);
    const [ox, oy] = inc(prevOdo[0], prevOdo[1], prevOdo[2], cur[0], cur[1]);
    out[i] = Math.hypot(rx - ox, ry - oy);
    prevOdo = cur;
  }
  return out;
}

/** Scans (1-based inclusive ranges) where `signal` exceeds `threshold` (or is below, if `below`). */
export function rangesWhere(signal: ArrayLike<number>, test: (v: number) => boolean): [number, number][] {
  const out: [number, number][] = [];
  let start = -1;
  for (let i = 0; i <= signal.length; i++) {
    const hit = i < signal.length && test(signal[i]!);
    if (hit && start < 0) start = i;
    if (!hit && start >= 0) {
      out.push([start + 1, i]);
      start = -1;
    }
  }
  return out;
}
