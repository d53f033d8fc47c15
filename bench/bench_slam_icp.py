"""ICP against Open3D's registration_icp and small_gicp on scan pairs of the simulated campus.

    .venv/bin/python -m bench.bench_slam_icp [--dataset /work/sim-data/campus] [--pairs 50]

All get the same reduced points (source voxel 0.25 m, target 0.1 m), the same start
(the odometry-gyro relative pose), distance limit and iteration cap, point-to-point;
small_gicp (1.0, `small_gicp.align` with registration_type "ICP", its k-d tree built per
pair inside the timing, as refpath's and Open3D's are, one thread like refpath's Horn
step; convergence at 1e-5 rad / 1e-5 m like refpath's tol) is the faster peer. Its GICP
row is for reference only (another cost function, covariances from 20 neighbours).
Pairs alternate between the implementations so that all see the same machine load.
Also times the k-d tree candidates for the closest-point search (scipy cKDTree vs
Open3D's tensor NearestNeighborSearch).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import UTC, datetime

import numpy as np
import open3d as o3d

from backend.algorithms import baselines, geometry, icp
from backend.store import resolve_dataset


def err(T_true, T):
    E = np.linalg.solve(T_true, T)
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(geometry.rotation_angle(E[:3, :3])))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--max-dist", type=float, default=0.5)
    ap.add_argument("--max-iter", type=int, default=50)
    ap.add_argument("--src-voxel", type=float, default=0.25)
    ap.add_argument("--tgt-voxel", type=float, default=0.1)
    a = ap.parse_args(argv)
    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "truth"])
    n = ds.manifest.n_scans
    idx = np.linspace(1, n - 1, a.pairs).astype(int)
    Tt = geometry.pose_to_matrix(ds.truth.poses)
    To = geometry.pose_to_matrix(baselines.odometry_gyro(ds).poses)
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                                             max_iteration=a.max_iter)
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    import small_gicp

    rows = {"refpath": [], "open3d": [], "small_gicp ICP": [], "small_gicp GICP": []}
    nn = {"ckdtree": [], "o3d_nns": []}
    for i in idx:
        src = icp.voxel_reduce(ds.scans[i], a.src_voxel)
        tgt = icp.voxel_reduce(ds.scans[i - 1], a.tgt_voxel)
        init = np.linalg.solve(To[i - 1], To[i])
        truth = np.linalg.solve(Tt[i - 1], Tt[i])
        t0 = time.perf_counter()
        r = icp.icp(src, tgt, init=init, max_dist=a.max_dist, max_iter=a.max_iter, tol=1e-5)
        t_ours = time.perf_counter() - t0
        ps = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
        pt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
        t0 = time.perf_counter()
        ro = o3d.pipelines.registration.registration_icp(ps, pt, a.max_dist, init, est, crit)
        t_o3d = time.perf_counter() - t0
        rows["refpath"].append((t_ours, *err(truth, r.transform), r.iterations))
        rows["open3d"].append((t_o3d, *err(truth, np.asarray(ro.transformation)), np.nan))
        for kind in ("ICP", "GICP"):
            t0 = time.perf_counter()
            st, ss = small_gicp.PointCloud(tgt), small_gicp.PointCloud(src)
            stree = small_gicp.KdTree(st)
            if kind == "GICP":
                small_gicp.estimate_covariances(st, stree, 20)
                small_gicp.estimate_covariances(ss, small_gicp.KdTree(ss), 20)
            rs = small_gicp.align(st, ss, stree, init, registration_type=kind, max_correspondence_distance=a.max_dist,
                                  max_iterations=a.max_iter, rotation_epsilon=1e-5, translation_epsilon=1e-5)
            rows[f"small_gicp {kind}"].append((time.perf_counter() - t0, *err(truth, np.asarray(rs.T_target_source)),
                                               rs.iterations))
        # closest-point search alone: one query of the moved source into the target
        q = geometry.transform_points(init, src)
        t0 = time.perf_counter()
        tree = icp.build_tree(tgt)
        tree.query(q, k=1, distance_upper_bound=a.max_dist, workers=-1)
        nn["ckdtree"].append(time.perf_counter() - t0)
        import open3d.core as o3c

        t0 = time.perf_counter()
        s = o3c.nns.NearestNeighborSearch(o3c.Tensor(tgt))
        s.knn_index()
        s.knn_search(o3c.Tensor(q), 1)
        nn["o3d_nns"].append(time.perf_counter() - t0)
    R = {k: np.array(v) for k, v in rows.items()}
    print(f"dataset {name}: {len(idx)} scan pairs, source voxel {a.src_voxel} m, target voxel {a.tgt_voxel} m, "
          f"distance limit {a.max_dist} m, iteration cap {a.max_iter}, point-to-point")
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, load average " + " / ".join(f"{v:.1f}" for v in os.getloadavg()))
    print("| ICP | median s/pair | mean s/pair | median trans. err [m] | mean trans. err [m] | mean rot. err [deg] |")
    print("|---|---|---|---|---|---|")
    for k, v in R.items():
        print(f"| {k} | {np.median(v[:, 0]):.4f} | {v[:, 0].mean():.4f} | {np.median(v[:, 1]):.4f} | {v[:, 1].mean():.4f} | "
              f"{v[:, 2].mean():.4f} |")
    for k in ("open3d", "small_gicp ICP"):
        print(f"time ratio refpath/{k} (medians): {np.median(R['refpath'][:, 0]) / np.median(R[k][:, 0]):.2f}")
    ratio = np.median(R["refpath"][:, 0]) / np.median(R["open3d"][:, 0])
    print(f"time ratio refpath/open3d (medians): {ratio:.2f}; per-pair ratio median "
          f"{np.median(R['refpath'][:, 0] / R['open3d'][:, 0]):.2f}; refpath mean iterations {np.nanmean(R['refpath'][:, 3]):.1f}")
    print(f"closest-point search (build + one query), median s: cKDTree {np.median(nn['ckdtree']):.4f}, "
          f"Open3D NearestNeighborSearch {np.median(nn['o3d_nns']):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
