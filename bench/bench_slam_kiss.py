"""metascan ICP against KISS-ICP on the same simulated campus scans.

    .venv/bin/python -m bench.bench_slam_kiss [--dataset /work/sim-data/campus] [--scans 300]
        [--set key=value ...] [--sequential] [--exact N]

KISS-ICP (1.x, its default pipeline: adaptive threshold, voxel map of max_range/100,
constant-velocity prediction; deskew off since the simulator's scans are already
motion-compensated and carry no per-point times) and refpath's metascan ICP (capped
voxel map, odometry-gyro prediction) run over the same scans, alternating scan by scan
(KISS-ICP registers scan i right after refpath did, from refpath's progress callback) so
that both see the same machine load; `--sequential` runs one after the other instead.
Both are scored against the truth with the paper's metric (aligned by the start pose).
`--exact N` also runs the exact metascan (every point, one k-d tree) over the first N
scans and prints the largest pose difference of the capped map against it (issue 5:
within 1 cm / 0.05 deg over the first 100 campus scans).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import UTC, datetime

import numpy as np

from backend.algorithms import baselines, geometry, metrics, slam
from backend.algorithms.trajectory import Trajectory
from backend.store import resolve_dataset


def _kiss():
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.deskew = False
    cfg.data.max_range = 80.0
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0
    return KissICP(cfg)


def _load():
    return "load average " + " / ".join(f"{v:.2f}" for v in os.getloadavg())


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--sequential", action="store_true", help="KISS-ICP over all scans first, then refpath")
    ap.add_argument("--exact", type=int, default=0, help="compare with the exact metascan over the first N scans")
    a = ap.parse_args(argv)
    overrides = {k: eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}

    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "truth"])
    n = min(a.scans, ds.manifest.n_scans)
    scans = [np.asarray(ds.scans[i], dtype=np.float64) for i in range(n)]
    truth = ds.truth.subset(slice(0, n))
    init = baselines.odometry_gyro(ds).poses[:n]
    cfg = slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind, **overrides)
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {_load()}")

    kiss = _kiss()
    k_poses, k_times = [], []

    def kiss_step(_=1):
        s = scans[len(k_times)]
        t0 = time.perf_counter()
        kiss.register_frame(s, np.zeros(len(s)))
        k_times.append(time.perf_counter() - t0)
        k_poses.append(kiss.last_pose.copy())

    if a.sequential:
        for _ in range(n):
            kiss_step()
    res = slam.run_strategy(scans, init, "metascan-icp", cfg, progress=None if a.sequential else kiss_step)
    rows = []
    tr = Trajectory.from_matrices(ds.scan_timestamps[:n], np.array(k_poses), indices=np.arange(n), name="kiss-icp")
    rows.append(("KISS-ICP", metrics.paper_scores(truth, tr), np.array(k_times)))
    tr = Trajectory(ds.scan_timestamps[:n], res.poses, indices=np.arange(n), name="metascan-icp")
    rows.append(("refpath metascan ICP", metrics.paper_scores(truth, tr), res.timings["total"]))
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {_load()}")
    print(f"dataset {name}, first {n} scans, {'one after the other' if a.sequential else 'alternating'}; "
          f"refpath config overrides {overrides or 'none'}")
    print("| method | position RMS [m] | e_max [m] | yaw RMS [deg] | median s/scan | mean s/scan |")
    print("|---|---|---|---|---|---|")
    for nm, sc, t in rows:
        print(f"| {nm} | {sc['rms_pos']:.3f} | {sc['max_pos']:.3f} | {sc['rms_yaw_deg']:.3f} | {np.median(t[1:]):.4f} | "
              f"{np.mean(t[1:]):.4f} |")
    print(f"time ratio refpath/KISS (median per scan): {np.median(rows[1][2][1:]) / np.median(rows[0][2][1:]):.2f}")
    if a.exact:
        m = min(a.exact, n)
        ex = slam.run_strategy(scans[:m], init[:m], "metascan-icp",
                               slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind, **overrides, exact_metascan=True))
        E = np.linalg.solve(geometry.pose_to_matrix(ex.poses), geometry.pose_to_matrix(res.poses[:m]))
        print(f"capped map vs exact metascan, first {m} scans: max {np.linalg.norm(E[:, :3, 3], axis=1).max():.4f} m, "
              f"{np.degrees(geometry.rotation_angle(E[:, :3, :3])).max():.4f} deg "
              f"(exact: median {np.median(ex.timings['total'][1:]):.3f} s/scan)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
