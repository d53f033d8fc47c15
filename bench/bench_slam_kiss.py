"""metascan ICP against KISS-ICP on the same simulated campus scans.

    .venv/bin/python -m bench.bench_slam_kiss [--dataset /work/sim-data/campus] [--scans 300]

KISS-ICP (1.x, its default pipeline: adaptive threshold, voxel map of max_range/100,
constant-velocity prediction; deskew off since the simulator's scans are already
motion-compensated and carry no per-point times) and refpath's metascan ICP (capped
voxel map, odometry-gyro prediction) run one after the other over the same scans.
Both are scored against the truth with the paper's metric (aligned by the start pose).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from backend.algorithms import baselines, metrics, slam
from backend.algorithms.trajectory import Trajectory
from backend.store import resolve_dataset


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--set", nargs="*", default=[])
    a = ap.parse_args(argv)
    overrides = {k: eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}  # noqa: S307 - bench-only CLI
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "truth"])
    n = min(a.scans, ds.manifest.n_scans)
    scans = [np.asarray(ds.scans[i], dtype=np.float64) for i in range(n)]
    truth = ds.truth.subset(slice(0, n))
    rows = []
    # KISS-ICP
    cfg = KISSConfig()
    cfg.data.deskew = False
    cfg.data.max_range = 80.0
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0
    k = KissICP(cfg)
    poses, times = [], []
    for s in scans:
        t0 = time.perf_counter()
        k.register_frame(s, np.zeros(len(s)))
        times.append(time.perf_counter() - t0)
        poses.append(k.last_pose.copy())
    tr = Trajectory.from_matrices(ds.scan_timestamps[:n], np.array(poses), indices=np.arange(n), name="kiss-icp")
    rows.append(("KISS-ICP", metrics.paper_scores(truth, tr), np.array(times)))
    # refpath metascan ICP
    init = baselines.odometry_gyro(ds).poses[:n]
    res = slam.run_strategy(scans, init, "metascan-icp", slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind, **overrides))
    tr = Trajectory(ds.scan_timestamps[:n], res.poses, indices=np.arange(n), name="metascan-icp")
    rows.append(("refpath metascan ICP", metrics.paper_scores(truth, tr), res.timings["total"]))
    print(f"dataset {name}, first {n} scans; refpath config overrides {overrides or 'none'}")
    print("| method | position RMS [m] | e_max [m] | yaw RMS [deg] | median s/scan | mean s/scan |")
    print("|---|---|---|---|---|---|")
    for nm, sc, t in rows:
        print(f"| {nm} | {sc['rms_pos']:.3f} | {sc['max_pos']:.3f} | {sc['rms_yaw_deg']:.3f} | {np.median(t[1:]):.4f} | "
              f"{np.mean(t[1:]):.4f} |")
    print(f"time ratio refpath/KISS (median per scan): {np.median(rows[1][2][1:]) / np.median(rows[0][2][1:]):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
