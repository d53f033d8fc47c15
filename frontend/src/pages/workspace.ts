// The supervision workspace: map with the reference (MCL) path, the current scan's virtual
// 2D scan coloured by distance to the nearest wall, particles and covariance; the timeline
// with signal and range tracks; marking with mouse and keyboard; everyone's ranges live.
// Loading is in workspace/load.ts, the controller in workspace/controller.ts.
import type { User } from "../api";
import { clampScan } from "../keys";
import { parseWorkspaceUrl } from "../urlstate";
import { Workspace } from "../workspace/controller";
import { SliceCache, openWorkspace, readsSupervision } from "../workspace/load";

export async function workspacePage(root: HTMLElement, user: User, name: string): Promise<void> {
  const url = parseWorkspaceUrl(location.search, location.hash);
  const enc = encodeURIComponent(name);
  const opening = await openWorkspace(name, url.traj, (n) => clampScan(url.scan ?? 1, n),
    (n) => new SliceCache((s) => `/api/datasets/${enc}/scans/${s}.bin`, n), readsSupervision(user.role));
  await new Workspace(root, user, name, opening).start();
}
