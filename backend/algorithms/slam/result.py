"""What a SLAM run returns: the final poses and each scan's pose history, as 3DTK's .frames files."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

# History type codes as in 3DTK's .frames files.
FRAME_ICP, FRAME_LUM = 1, 3


@dataclass
class SlamResult:
    strategy: str
    poses: np.ndarray  # (n, 6) final poses
    history_scan: np.ndarray  # (H,) scan index of each history entry
    history_step: np.ndarray  # (H,) the scan being processed when it was written
    history_poses: np.ndarray  # (H, 6)
    history_type: np.ndarray  # (H,) FRAME_ICP | FRAME_LUM
    timings: dict  # per-scan arrays (n,): icp, lum, total seconds
    edges: np.ndarray  # (E, 2) pose graph edges (j, k)
    icp_stats: dict  # per-scan arrays: iterations, pairs, rmse, converged
    relaxations: list = field(default_factory=list)  # per relaxation: step, iterations, seconds, ...
    config: dict = field(default_factory=dict)
    nodes: np.ndarray | None = None  # scan indices that are graph nodes (all, unless min_move > 0)
    notes: list = field(default_factory=list)  # what the run did not do as configured, and why

    def reindexed(self, scan_ids: np.ndarray) -> SlamResult:
        """This result with processing position k renamed to scan scan_ids[k] (distinct ids):
        scan indices in history, edges, nodes and relaxations mapped, per-scan arrays (poses,
        timings, stats) sorted by scan id."""
        ids = np.asarray(scan_ids, np.int64)
        by_id = np.argsort(ids, kind="stable")

        def per_scan(d: dict) -> dict:
            return {k: np.asarray(v)[by_id] for k, v in d.items()}

        return replace(self, poses=self.poses[by_id], history_scan=ids[self.history_scan],
                       history_step=ids[self.history_step], timings=per_scan(self.timings),
                       edges=ids[self.edges], icp_stats=per_scan(self.icp_stats),
                       relaxations=[{**r, "step": int(ids[r["step"]])} for r in self.relaxations],
                       nodes=None if self.nodes is None else ids[self.nodes])
