"""`refpath register`'s ICP against Open3D's multi-scale point-to-point ICP, pairs with known transforms.

    .venv/bin/python -m bench.bench_register [--pairs 4] [--dataset /tmp/x/campus-mini]

Open3D's recipe (issue 21): both clouds reduced at 0.5, 0.25, 0.1, 0.05 m in turn,
pairing distance twice the voxel, 50 iterations each, point-to-point. Against it
`icp.register` with its defaults and with the settings before issue 21
(`icp.PREVIOUS_SETTINGS`: raw k = 10 normals, last stage on the unreduced source).
All three run on each pair in turn (same machine load), from the identity unless the
set says otherwise. Pair sets (bench/register_pairs.py):

- uos-rescan: two rescans of the real 3DTK scan uos/scan000.3d (0.2 x 2 deg grid, the
  second scanner 1 m away); seed 11 is the set the defaults were chosen on ("seen"), the
  others were not: 3 cm range noise (seed 12), 2 m apart on a 0.5 deg grid (seed 13);
- uos-half: disjoint random halves of the real scan, one moved (seed 21);
- street: a synthetic 16-ring lidar in a street of boxes, 0.5-1.5 m apart; seed 1 seen,
  seed 2 not;
- campus (with --dataset): consecutive scans of a simulated dataset, started from the
  odometry-gyro relative pose.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import open3d as o3d

from backend.algorithms import geometry, icp
from bench import register_pairs as rp

SCAN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "uos" / "scan000.3d"


def open3d_recipe(src, tgt, init, voxels=(0.5, 0.25, 0.1, 0.05), iterations=50):
    reg = o3d.pipelines.registration
    ps = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    pt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
    T = np.array(init, dtype=np.float64)
    est = reg.TransformationEstimationPointToPoint()
    for v in voxels:
        r = reg.registration_icp(ps.voxel_down_sample(v), pt.voxel_down_sample(v), 2 * v, T, est,
                                 reg.ICPConvergenceCriteria(max_iteration=iterations))
        T = np.asarray(r.transformation)
    return T


def err(T_true, T):
    E = np.linalg.solve(T_true, T)
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(geometry.rotation_angle(E[:3, :3])))


METHODS = {
    "refpath register (defaults)": lambda s, t, T0: icp.register(s, t, init=T0).transform,
    "refpath register (before issue 21)": lambda s, t, T0: icp.register(s, t, init=T0, **icp.PREVIOUS_SETTINGS).transform,
    "Open3D multi-scale point-to-point": open3d_recipe,
}


def pair_sets(n, dataset=None):
    from backend.formats.pointclouds import read_pointcloud

    real = read_pointcloud(SCAN).points.astype(np.float64)
    eye = np.eye(4)

    def rescans(seed, **kw):
        rng = np.random.default_rng(seed)
        return [(*rp.viewpoint_pair(real, rng, **kw), eye) for _ in range(n)]

    sets = [("uos-rescan, 1 m, 0.2x2 deg (seen)", lambda: rescans(11)),
            ("uos-rescan, 3 cm noise", lambda: rescans(12, noise=0.03)),
            ("uos-rescan, 2 m, 0.5x0.5 deg", lambda: rescans(13, step=2.0, res_deg=(0.5, 0.5))),
            ("uos-half", lambda: [(*rp.subsample_pair(real, np.random.default_rng(21 + i)), eye) for i in range(n)]),
            ("street, 16 rings (seen)", lambda: [(*rp.street_pair(np.random.default_rng(1 + 100 * i)), eye)
                                                 for i in range(n)]),
            ("street, 16 rings", lambda: [(*rp.street_pair(np.random.default_rng(2 + 100 * i)), eye) for i in range(n)])]
    if dataset:
        sets.append((f"campus {Path(dataset).name}, consecutive, odometry-gyro start", lambda: _campus(dataset, n)))
    return sets


def _campus(path, n):
    from backend.algorithms import baselines
    from backend.store import resolve_dataset

    store, name = resolve_dataset(path)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "truth"])
    Tt = geometry.pose_to_matrix(ds.truth.poses)
    To = geometry.pose_to_matrix(baselines.odometry_gyro(ds).poses)
    idx = np.linspace(1, ds.manifest.n_scans - 1, n).astype(int)
    return [(np.asarray(ds.scans[i], np.float64), np.asarray(ds.scans[i - 1], np.float64),
             np.linalg.solve(Tt[i - 1], Tt[i]), np.linalg.solve(To[i - 1], To[i])) for i in idx]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=4, help="pairs per set")
    ap.add_argument("--dataset", default=None, help="also consecutive pairs of this simulated dataset")
    a = ap.parse_args(argv)
    if not SCAN.exists():
        print(f"{SCAN} is absent (the real scan of ../shared/data)", file=sys.stderr)
        return 2
    load = " / ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, load average {load}, {os.cpu_count()} cores")
    print("| pairs | method | median trans. err [cm] | median rot. err [deg] | max trans. err [cm] | median s/pair |")
    print("|---|---|---|---|---|---|")
    all_t = {m: [] for m in METHODS}
    for label, make in pair_sets(a.pairs, a.dataset):
        rows = {m: [] for m in METHODS}
        for s, t, T, T0 in make():
            for m, f in METHODS.items():
                t0 = time.perf_counter()
                Te = f(s, t, T0)
                dt = time.perf_counter() - t0
                rows[m].append((*err(T, Te), dt))
                all_t[m].append(dt)
        for m, v in rows.items():
            v = np.array(v)
            print(f"| {label} | {m} | {100 * np.median(v[:, 0]):.2f} | {np.median(v[:, 1]):.3f} | "
                  f"{100 * v[:, 0].max():.2f} | {np.median(v[:, 2]):.2f} |", flush=True)
    med = {m: float(np.median(v)) for m, v in all_t.items()}
    o3d_m = med["Open3D multi-scale point-to-point"]
    print("median s/pair over all pairs: " + ", ".join(f"{m} {v:.2f} ({v / o3d_m:.2f}x Open3D)" for m, v in med.items()))
    load = " / ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, load average {load}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
