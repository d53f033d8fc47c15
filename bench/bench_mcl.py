"""Benchmark of the reference path (virtual scans, distance field, MCL) on a simulated campus.

    .venv/bin/python -m bench.bench_mcl [--dataset /work/sim-data/campus] [--repeats 3]

Measures, on all scans of the dataset:
- virtual-scan extraction (classification + projection + downsampling), once;
- the MCL filter with 200 and with 5,000 particles (median of --repeats runs);
and side by side with peers in the same run:
- distance field: ours (tiled, exact point-to-segment distances) vs scipy's
  distance_transform_edt on the rasterised map (dense grid) at the same 5 cm;
- local PCA (normals + eigenvalues) of one scan: ours (cKDTree + closed-form 3x3
  eigen) vs Open3D's estimate_normals (normals only) with the same k.
Times are wall clock and process CPU time: this 2-core machine is shared, so CPU time
is the steadier figure. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np


def _timed(fn, repeats=1):
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus), "runs": repeats}, out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-vs", action="store_true", help="take the stored classes' virtual scans (no extraction)")
    ap.add_argument("--global-only", action="store_true", help="only the global-localisation runs")
    ap.add_argument("--global-starts", default="0,300,600", help="0-based scans to start global localisation at")
    ap.add_argument("--global-seeds", type=int, default=3)
    ap.add_argument("--classify-only", action="store_true",
                    help="only wall precision / recall against the stored true classes (every 46th scan)")
    a = ap.parse_args(argv)

    from scipy import ndimage

    from backend.algorithms import mcl, pointcloud, refmap, virtual_scan
    from backend.algorithms.geometry import wrap_angle
    from backend.algorithms.ranges import mask_from_ranges
    from backend.store import resolve_dataset

    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "map", "truth"])
    n = ds.manifest.n_scans
    poses = ds.odometry_gyro.at_times(ds.scan_timestamps)
    out = {"dataset": name, "n_scans": n, "machine": {"nproc": os.cpu_count(), "cpu": platform.processor() or
                                                      platform.machine(), "loadavg_start": os.getloadavg()}}

    inc = mcl.odometry_increments(poses[:, [0, 1, 5]])
    tr = ds.truth.poses if ds.truth is not None else None
    seg = ds.map.segments
    if a.classify_only:
        from backend.dataset import CLASS_WALL

        tp = fp = fn = 0
        per = []
        for i in range(0, n, 46):
            lv = virtual_scan.level_points(ds.scans[i], poses[i, 3], poses[i, 4])
            pred = pointcloud.classify(lv) == CLASS_WALL
            true = ds.scans.classes_of(i) == CLASS_WALL
            a_, b_, c_ = (int(np.count_nonzero(x)) for x in (pred & true, pred & ~true, ~pred & true))
            tp, fp, fn = tp + a_, fp + b_, fn + c_
            if a_ + b_ and a_ + c_:  # scans without any (true or found) wall point have no score
                per.append({"scan": i + 1, "precision": a_ / (a_ + b_), "recall": a_ / (a_ + c_)})
        out["classification"] = {"scans": len(per), "wall_precision": tp / max(tp + fp, 1),
                                 "wall_recall": tp / max(tp + fn, 1),
                                 "min_scan_precision": min(p["precision"] for p in per),
                                 "min_scan_recall": min(p["recall"] for p in per), "per_scan": per}
        print(json.dumps(out, indent=2))
        return out
    if a.global_only:
        starts = [int(v) for v in a.global_starts.split(",")]
        field = refmap.distance_field(seg, building_ids=ds.map.building_ids)
        vcfg = virtual_scan.VirtualScanConfig()
        vs_of = {}
        runs = []
        for s0 in starts:
            for i in range(s0, min(s0 + 40, n)):
                if i not in vs_of:
                    vs_of[i] = virtual_scan.virtual_scan(ds.scans[i], poses[i, 3], poses[i, 4], vcfg, index=i)[0]
            idx = list(range(s0, min(s0 + 40, n)))
            for seed in range(a.global_seeds):
                cfg = mcl.MclConfig(init_pose=None, seed=seed, keep_particles=False)
                t, c = time.perf_counter(), time.process_time()
                r = mcl.run_mcl([vs_of[i] for i in idx], inc[idx], field, cfg)
                e = np.hypot(*(r.estimates[:, :2] - tr[idx, :2]).T)
                bad = np.flatnonzero(e > 0.3)
                runs.append({"start_scan": s0 + 1, "seed": seed, "scans_to_converge": int(bad[-1] + 1) if len(bad) else 0,
                             "final_error_m": float(e[-1]), "wall_s": time.perf_counter() - t,
                             "cpu_s": time.process_time() - c})
        out["global_localisation"] = {"particles": mcl.MclConfig().global_particles, "window_scans": 40,
                                      "converged_below_m": 0.3, "runs": runs}
        print(json.dumps(out, indent=2))
        return out

    vcfg = virtual_scan.VirtualScanConfig(use_true_classes=a.skip_vs)
    t_vs, vs = _timed(lambda: virtual_scan.extract_virtual_scans(ds.scans, poses[:, 3:5], vcfg))
    out["virtual_scans"] = {**t_vs, "per_scan_cpu_ms": 1000 * t_vs["cpu_s"] / n, "true_classes": a.skip_vs}

    t_f, field = _timed(lambda: refmap.distance_field(seg, building_ids=ds.map.building_ids))
    # peer: rasterise the segments at 5 cm and run the exact Euclidean distance transform
    def edt():
        res = 0.05
        lo = seg.reshape(-1, 2).min(axis=0) - 2.0
        hi = seg.reshape(-1, 2).max(axis=0) + 2.0
        shape = tuple(np.ceil((hi - lo)[::-1] / res).astype(int))
        occ = np.ones(shape, dtype=bool)
        for x1, y1, x2, y2 in seg:
            k = int(np.ceil(np.hypot(x2 - x1, y2 - y1) / (res / 2))) + 1
            t = np.linspace(0, 1, k)
            c = ((x1 + (x2 - x1) * t - lo[0]) / res).astype(int)
            r = ((y1 + (y2 - y1) * t - lo[1]) / res).astype(int)
            occ[r, c] = False
        return lo, res, (ndimage.distance_transform_edt(occ) * res).astype(np.float32)

    t_e, (lo, res, dense) = _timed(edt)
    rng = np.random.default_rng(0)
    q = rng.uniform(lo + 1, lo + np.array(dense.shape[::-1]) * res - 1, (200_000, 2))
    exact = np.minimum(refmap.point_segment_distance(q, seg)[0], field.max_distance)
    ours = field.lookup(q, "nearest")
    cells = ((q - lo) / res).astype(int)
    theirs = np.minimum(dense[cells[:, 1], cells[:, 0]], field.max_distance)
    out["distance_field"] = {
        "ours": {**t_f, "bytes": field.nbytes, "max_err_m": float(np.abs(ours - exact).max()),
                 "mean_err_m": float(np.abs(ours - exact).mean())},
        "scipy_edt_raster": {**t_e, "bytes": int(dense.nbytes), "max_err_m": float(np.abs(theirs - exact).max()),
                             "mean_err_m": float(np.abs(theirs - exact).mean())},
    }
    del dense

    # peer: local PCA on one scan
    import open3d as o3d

    cent, _, _ = pointcloud.voxel_reduce(ds.scans[100], 0.15)
    t_ours, _ = _timed(lambda: pointcloud.local_pca(cent, 8), a.repeats * 3)

    def o3d_normals():
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cent))
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(8))
        return np.asarray(pcd.normals)

    t_o3d, _ = _timed(o3d_normals, a.repeats * 3)
    out["local_pca_one_scan"] = {"points": len(cent), "ours": t_ours, "open3d_estimate_normals": t_o3d}

    designed = ds.manifest.extra.get("landmark_poor")
    out["mcl"] = {}
    for n_p in (200, 5000):
        cfg = mcl.MclConfig(n_particles=n_p, init_pose=tuple(tr[0, [0, 1, 5]]) if tr is not None else None,
                            keep_particles=False)
        walls, cpus, res_ = [], [], None
        for rep in range(a.repeats):
            t, c = time.perf_counter(), time.process_time()
            res_ = mcl.run_mcl(vs.scans, inc, field, cfg)
            walls.append(res_.filter_seconds)
            cpus.append(time.process_time() - c)
        entry = {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus), "runs": a.repeats}
        if tr is not None and designed:
            m = ~mask_from_ranges([tuple(designed)], n)
            e = np.hypot(*(res_.estimates[:, :2] - tr[:, :2]).T)
            ey = np.degrees(np.abs(wrap_angle(res_.estimates[:, 2] - tr[:, 5])))
            entry.update(position_rms_m=float(np.sqrt(np.mean(e[m] ** 2))),
                         yaw_rms_deg=float(np.sqrt(np.mean(ey[m] ** 2))))
        out["mcl"][str(n_p)] = entry
    out["mcl"]["ratio_5000_vs_200_cpu"] = out["mcl"]["5000"]["cpu_s"] / out["mcl"]["200"]["cpu_s"]
    out["distance_field"]["ratio_edt_vs_ours_cpu"] = t_e["cpu_s"] / t_f["cpu_s"]
    out["local_pca_one_scan"]["ratio_open3d_vs_ours_wall"] = t_o3d["wall_s"] / t_ours["wall_s"]
    out["machine"]["loadavg_end"] = os.getloadavg()
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
