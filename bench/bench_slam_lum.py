"""LUM's sparse linear solve against GTSAM (Levenberg-Marquardt) on the same pose graph.

    .venv/bin/python -m bench.bench_slam_lum [--dataset /work/sim-data/campus] [--scans 150]

The graph: pairwise ICP poses of the first N campus scans, sequential edges plus an edge
for every pair of poses closer than 5 m. Per edge, LUM's linearised constraint (D̄, C^-1
from the closest points at the start poses) is turned into a relative-pose measurement
and its information in GTSAM's tangent space (Pose3: rotation first, right perturbation),
so both optimise the same quadratic model. Reported: time of one LUM linear solve (sparse
factorisation) vs GTSAM LM to convergence, and the final pose error against the truth of
(a) one LUM solve, (b) GTSAM LM, (c) full LUM (re-pairing closest points every iteration).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from backend.algorithms import baselines, geometry, lum, slam
from backend.algorithms.icp import build_tree, voxel_reduce
from backend.store import resolve_dataset


def adjoint_inv(B):
    """Adjoint of inv(B) in (w, v) ordering: maps a left twist to the right twist of B."""
    R, t = B[:3, :3], B[:3, 3]
    Rt = R.T
    S = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    A = np.zeros((6, 6))
    A[:3, :3] = Rt
    A[3:, 3:] = Rt
    A[3:, :3] = -Rt @ S
    return A


def to_gtsam(T, ests, centre):
    import gtsam

    graph = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    for i, Ti in enumerate(T):
        vals.insert(i, gtsam.Pose3(Ti))
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(T[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    P = np.zeros((6, 6))
    P[:3, 3:], P[3:, :3] = np.eye(3), np.eye(3)  # (t, w) <-> (w, v)
    C = np.eye(4)
    C[:3, 3] = -centre
    for e in ests:
        Ej = lum.apply_delta(T[e.j][None], e.dbar[None], centre)[0]  # pose j moved by D̄
        meas = np.linalg.solve(Ej, T[e.k])
        # error of the relative pose under a left twist delta of pose j: xi = -Ad(B^-1) delta
        J = -adjoint_inv(C @ T[e.k]) @ P
        Ji = np.linalg.inv(J)
        info = Ji.T @ e.info @ Ji
        info = 0.5 * (info + info.T)
        graph.add(gtsam.BetweenFactorPose3(e.j, e.k, gtsam.Pose3(meas), gtsam.noiseModel.Gaussian.Information(info)))
    return graph, vals


def pos_err(T, truth):
    A = truth[0] @ np.linalg.inv(T[0])
    P = A @ T
    return float(np.sqrt(np.mean(np.sum((P[:, :2, 3] - truth[:, :2, 3]) ** 2, axis=1))))


def main(argv=None):
    import gtsam

    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--scans", type=int, default=150)
    a = ap.parse_args(argv)
    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "truth"])
    n = min(a.scans, ds.manifest.n_scans)
    scans = [np.asarray(ds.scans[i], dtype=np.float64) for i in range(n)]
    cfg = slam.SlamConfig(voxel=0.5)
    res = slam.run_strategy(scans, baselines.odometry_gyro(ds).poses[:n], "pairwise-icp", cfg)
    T = geometry.pose_to_matrix(res.poses)
    truth = geometry.pose_to_matrix(ds.truth.poses[:n])
    edges = [(i, i + 1) for i in range(n - 1)]
    for k in range(n):
        edges += [(j, k) for j in range(k - 1) if np.linalg.norm(T[j, :3, 3] - T[k, :3, 3]) < cfg.loop_dist]
    pts = [voxel_reduce(s, cfg.lum_voxel)[: cfg.lum_max_points] for s in scans]
    trees = [build_tree(voxel_reduce(s, cfg.model_voxel)) for s in scans]
    # one LUM iteration = correspondences + one sparse solve; time the solve alone
    one = lum.relax(T, edges, pts, trees, max_dist=cfg.lum_max_dist, max_iter=1, min_pairs=cfg.lum_min_pairs,
                    keep_edges=set(edges[: n - 1]))
    ests = one.last_estimates
    centre = T[:, :3, 3].mean(axis=0)
    solves = []
    for _ in range(5):
        t0 = time.perf_counter()
        delta, _ = lum.solve_graph(n, ests, fixed=0)
        solves.append(time.perf_counter() - t0)
    T_one = lum.apply_delta(T, delta, centre)
    graph, vals = to_gtsam(T, ests, centre)
    params = gtsam.LevenbergMarquardtParams()
    t0 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, vals, params)
    out = opt.optimize()
    t_g = time.perf_counter() - t0
    T_g = np.array([out.atPose3(i).matrix() for i in range(n)])
    t0 = time.perf_counter()
    full = lum.relax(T, edges, pts, trees, max_dist=cfg.lum_max_dist, max_iter=cfg.lum_max_iter, tol=cfg.lum_tol,
                     min_pairs=cfg.lum_min_pairs, keep_edges=set(edges[: n - 1]), max_dist_start=cfg.lum_max_dist_start)
    t_full = time.perf_counter() - t0
    print(f"dataset {name}, first {n} scans: {len(ests)} edges used of {len(edges)}, 6x{n} unknowns")
    print("| solver | seconds | position RMS vs truth [m] |")
    print("|---|---|---|")
    print(f"| pairwise ICP (start) | - | {pos_err(T, truth):.3f} |")
    print(f"| LUM one sparse solve (median of 5) | {np.median(solves):.4f} | {pos_err(T_one, truth):.3f} |")
    print(f"| GTSAM Levenberg-Marquardt ({opt.iterations()} iterations) | {t_g:.4f} | {pos_err(T_g, truth):.3f} |")
    print(f"| LUM full ({full.iterations} iterations, re-pairing; solve {full.solve_seconds:.3f} s) | {t_full:.2f} | "
          f"{pos_err(full.poses, truth):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
