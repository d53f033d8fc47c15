"""LUM's fixed point at the true poses: how far does a relaxation started at the truth move?

    .venv/bin/python -m bench.bench_slam_lum_truth [--dataset /work/sim-data/campus] [--scans N]
        [--set key=value ...]

Builds LUM's inputs as `slam.run_strategy` does (3D defaults plus `--set`): per scan its
reduced points, model tree and normals; the edges are the sequential ones and every loop
edge the detector finds at the true poses. Then (1) each sequential edge's estimate at the
truth (its yaw is the edge's error: it should be zero), and (2) one relaxation of all nodes
from the truth, with the error of the result against the truth. If (2) is the LUM
strategies' error, that error is the graph's (its edges' quality), not ICP's.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from backend.algorithms import geometry, lum, slam
from backend.algorithms.icp import build_tree, voxel_reduce
from backend.store import resolve_dataset


def lum_inputs(ds, n: int, cfg: slam.SlamConfig):
    pts, trees, nrms = [], [], []
    for i in range(n):
        s = np.asarray(ds.scans[i], float)
        mp = voxel_reduce(s, cfg.model_voxel)
        trees.append(build_tree(mp))
        nrms.append(slam._normals(mp, cfg))
        pts.append(slam.lum_points(s, cfg))
    return pts, trees, nrms


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--scans", type=int, default=None)
    ap.add_argument("--set", nargs="*", default=[])
    a = ap.parse_args(argv)
    overrides = {k: eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "truth"])
    n = ds.manifest.n_scans if a.scans is None else min(a.scans, ds.manifest.n_scans)
    cfg = slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind, **overrides)
    T = geometry.pose_to_matrix(ds.truth.poses[:n])
    pts, trees, nrms = lum_inputs(ds, n, cfg)
    normals = nrms if slam._lum_method(cfg) == "plane" else None
    seq = [(i - 1, i) for i in range(1, n)]
    edges = list(seq)
    for m in range(1, n):
        edges += [e for e in slam.detect_loop_edges(T, m, cfg) if e[1] - e[0] > 1]
    edges = list(dict.fromkeys(edges))
    print(f"dataset {name}, {n} scans, {len(seq)} sequential + {len(edges) - len(seq)} loop edges at the truth; "
          f"overrides {overrides or 'none'}")

    centre = T[:, :3, 3].mean(axis=0)
    yaw = []
    for j, k in seq:
        c = lum.correspondences(T[j], T[k], trees[j], pts[k], cfg.lum_max_dist, None if normals is None else nrms[j])
        if normals is None:
            dbar, _, _ = lum.edge_estimate(c[0], c[1], centre)
        else:
            dbar, _, _ = lum.edge_estimate_plane(c[0], c[1], c[2], centre, 1e-3, cfg.lum_point_weight)
        yaw.append(np.degrees(dbar[5]))
    yaw = np.array(yaw)
    print(f"sequential edges at the truth: yaw error mean {yaw.mean():.5f} deg, std {yaw.std():.5f} deg")

    t0 = time.perf_counter()
    r = lum.relax(T, edges, pts, trees, max_dist=cfg.lum_max_dist, max_iter=cfg.lum_max_iter, tol=cfg.lum_tol,
                  min_pairs=cfg.lum_min_pairs, keep_edges=set(seq), max_dist_start=cfg.lum_max_dist_start,
                  normals=normals, reuse_dist=cfg.lum_reuse_dist, min_overlap=cfg.lum_min_overlap,
                  robust=cfg.lum_robust, point_weight=cfg.lum_point_weight)
    dp = np.linalg.norm(r.poses[:, :2, 3] - T[:, :2, 3], axis=1)
    dyaw = np.degrees(geometry.wrap_angle(np.arctan2(r.poses[:, 1, 0], r.poses[:, 0, 0])
                                          - np.arctan2(T[:, 1, 0], T[:, 0, 0])))
    print(f"relaxation from the truth: {time.perf_counter() - t0:.0f} s, {r.iterations} iterations; moved "
          f"RMS {np.sqrt(np.mean(dp ** 2)):.4f} m (max {dp.max():.4f} m), yaw RMS {np.sqrt(np.mean(dyaw ** 2)):.4f} deg")
    at = [i for i in (100, 400, 660, 700, 900, n) if i <= n]
    print("moved at scans " + " / ".join(map(str, at)) + ": " + " / ".join(f"{dp[i - 1]:.3f}" for i in at) + " m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
