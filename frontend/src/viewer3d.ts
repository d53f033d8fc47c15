// Opening the 3D view (viser behind the app's /viewer3d/{id}/ proxy): which scans, which
// trajectories. Kept apart from the workspace so the choice is unit-tested.
import { normalise } from "./ranges";

export const MAX_VIEWER_SCANS = 400; // the server refuses longer ranges (the browser would crawl)

export interface ViewerRequest {
  trajectory_id: number;
  first: number;
  last: number;
  extra_trajectory_ids: number[];
}

export interface ViewerInfo extends ViewerRequest {
  id: string;
  url: string;
  dataset: string;
  n_points: number;
  reused: boolean;
}

/** The selection if there is one (clipped to MAX_VIEWER_SCANS around its start), else
 * ten scans either side of the current one; always inside 1..n. */
export function viewerRange(sel: { first: number; last: number } | null, scan: number, n: number,
  max = MAX_VIEWER_SCANS): [number, number] {
  let [a, b] = sel ? normalise(sel.first, sel.last) : [scan - 10, scan + 10];
  a = Math.max(1, Math.min(n, a));
  b = Math.max(a, Math.min(n, b));
  if (b - a + 1 > max) b = a + max - 1;
  return [a, b];
}

/** The request body: the reference run's poses place the scans; the other trajectories
 * shown on the map (layer ids `traj-<id>`) are drawn as lines too. */
export function viewerRequest(refId: number, range: [number, number], visibleLayers: string[]): ViewerRequest {
  const extra = visibleLayers
    .map((id) => /^traj-(\d+)$/.exec(id))
    .filter((m): m is RegExpExecArray => m !== null)
    .map((m) => Number(m[1]))
    .filter((id) => id !== refId);
  return { trajectory_id: refId, first: range[0], last: range[1], extra_trajectory_ids: [...new Set(extra)].sort((x, y) => x - y).slice(0, 8) };
}
