"""metascan ICP against KISS-ICP on the same simulated campus scans.

    .venv/bin/python -m bench.bench_slam_kiss [--dataset /work/sim-data/campus] [--scans 300]
        [--prior odometry|none|both] [--set key=value ...] [--sequential] [--exact N]

KISS-ICP (1.x, its default pipeline: adaptive threshold, voxel map of max_range/100, its
own deskew as its docs advise) and refpath's metascan ICP (capped voxel map) run in two
settings, reported apart (issue 21: the earlier table ran KISS-ICP without the odometry
refpath had):

- `odometry`: both start each scan from the odometry-gyro increment. KISS-ICP gets the raw
  scans (re-made from the simulation's seed, with each point's time) and deskews them with
  that increment; refpath gets the recorder's scans, compensated with the same odometry.
- `none`: no odometry for either. Both get the raw (skewed) scans and predict with a
  constant velocity; KISS-ICP deskews with its own prediction, refpath has no deskew.

KISS-ICP's poses are those of each scan's end (its deskew's reference), i.e. of the next
scan's start, and are scored against that truth. The two run alternating scan by scan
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


def _kiss(deskew: bool = True):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.deskew = deskew
    cfg.data.max_range = 80.0
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0
    return KissICP(cfg)


def raw_scans(ds, n):
    """The first n scans as the scanner took them (before the recorder's motion compensation)
    with each point's time in the scan (0 = first line, 1 = a scan period later), re-made from
    the dataset's simulation seed; checked against the stored scans' point counts."""
    from backend.hardware.scandrive import raw_to_points
    from backend.hardware.simulate import raw_scan

    source, seed = ds.manifest.provenance.get("source", ""), ds.manifest.provenance.get("seed")
    world = source.removeprefix("builtin:")
    if world not in ("campus", "campus-mini") or seed is None:
        raise SystemExit(f"{ds.manifest.name}: not a built-in simulated world ({source!r}); raw scans unknown")
    out = []
    for i in range(n):
        raw, _ = raw_scan(world, int(seed), i)
        c = raw.config
        pts, mask = raw_to_points(raw)
        if len(pts) != len(ds.scans[i]):
            raise SystemExit(f"scan {i + 1}: re-made raw scan has {len(pts)} points, the dataset {len(ds.scans[i])} "
                             "(simulated with other settings?)")
        t = np.broadcast_to(c.line_time_offsets()[:, None] / c.scan_period, (c.n_lines, c.n_beams)).reshape(-1)[mask]
        out.append((pts.astype(np.float64), np.ascontiguousarray(t, dtype=np.float64)))
    return out


def _load():
    return "load average " + " / ".join(f"{v:.2f}" for v in os.getloadavg())


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--prior", choices=["odometry", "none", "both"], default="both",
                    help="odometry: both start each scan from the odometry-gyro increment (KISS-ICP deskews the raw "
                         "scan with it, refpath reads the recorder's compensated scans); none: both see the raw "
                         "scans and predict with a constant velocity (KISS-ICP also deskews with it)")
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--sequential", action="store_true", help="KISS-ICP over all scans first, then refpath")
    ap.add_argument("--exact", type=int, default=0, help="compare with the exact metascan over the first N scans")
    a = ap.parse_args(argv)
    overrides = {k: eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}

    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "truth"])
    n = min(a.scans, ds.manifest.n_scans)
    scans = [np.asarray(ds.scans[i], dtype=np.float64) for i in range(n)]
    raw = raw_scans(ds, n)
    period = float(ds.manifest.extra.get("scan_period", 1.2))
    truth = ds.truth.subset(slice(0, n))
    og = baselines.odometry_gyro(ds).poses
    init = og[:n]
    O = geometry.pose_to_matrix(og)
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {_load()}")
    print(f"dataset {name}, first {n} scans, {'one after the other' if a.sequential else 'alternating'}; "
          f"refpath config overrides {overrides or 'none'}")
    print("| prior | method | position RMS [m] | e_max [m] | yaw RMS [deg] | median s/scan | mean s/scan |")
    print("|---|---|---|---|---|---|---|")
    settings = ["odometry", "none"] if a.prior == "both" else [a.prior]
    for prior in settings:
        kw = dict(overrides) if prior == "odometry" else {**overrides, "prediction": "constant-velocity"}
        cfg = slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind, **kw)
        kiss = _kiss(deskew=True)
        k_poses, k_times = [], []

        def kiss_step(_=1, kiss=kiss, k_poses=k_poses, k_times=k_times, prior=prior):
            i = len(k_times)
            pts, t = raw[i]
            t0 = time.perf_counter()
            if prior == "odometry":
                # KISS-ICP predicts last_pose @ last_delta and deskews with last_delta: the odometry's
                # increment over this scan (scans follow each other without a gap)
                j = min(i, len(O) - 2)
                kiss.last_delta = np.linalg.solve(O[j], O[j + 1])
            kiss.register_frame(pts, t)
            k_times.append(time.perf_counter() - t0)
            k_poses.append(kiss.last_pose.copy())

        if a.sequential:
            for _ in range(n):
                kiss_step()
        src = scans if prior == "odometry" else [p for p, _ in raw]
        res = slam.run_strategy(src, init, "metascan-icp", cfg, progress=None if a.sequential else kiss_step)
        # KISS-ICP deskews each scan to its last point's time (a period after the first line): its pose i
        # is the robot at scan i + 1's start; scored against that truth (scans 2..n).
        tk = Trajectory.from_matrices(ds.scan_timestamps[1:n], np.array(k_poses[:-1]), indices=np.arange(1, n),
                                      name="kiss-icp")
        rows = [("KISS-ICP 1.3 (own deskew)", metrics.paper_scores(truth.subset(slice(1, n)), tk), np.array(k_times))]
        tr = Trajectory(ds.scan_timestamps[:n], res.poses, indices=np.arange(n), name="metascan-icp")
        label = "refpath metascan ICP" + (" (recorder's compensated scans)" if prior == "odometry" else " (raw scans)")
        rows.append((label, metrics.paper_scores(truth, tr), res.timings["total"]))
        for nm, sc, t in rows:
            print(f"| {prior} | {nm} | {sc['rms_pos']:.3f} | {sc['max_pos']:.3f} | {sc['rms_yaw_deg']:.3f} | "
                  f"{np.median(t[1:]):.4f} | {np.mean(t[1:]):.4f} |", flush=True)
        print(f"prior {prior}: time ratio refpath/KISS (median per scan) "
              f"{np.median(rows[1][2][1:]) / np.median(rows[0][2][1:]):.2f}", flush=True)
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {_load()}; scan period {period} s")
    if a.exact:
        cfg = slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind, **overrides)
        res = slam.run_strategy(scans, init, "metascan-icp", cfg)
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
