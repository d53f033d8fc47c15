"""How accurate can the reference be? MCL's floor and the refined reference on a simulated campus.

    nice -n 19 .venv/bin/python -m bench.bench_reference [--dataset /work/sim-data/campus] [--part floor,refine]

- floor: MCL with the stored (surveyed, <= 4 cm corner noise) map and with the exact map
  (the simulator's true building outlines, `campus_world(survey_noise=0)`), with 200 / 1,000
  / 5,000 particles and 100 / 300 / 1,000 virtual-scan points, over several seeds; position
  and yaw RMS against the truth over the valid scans (outside the designed landmark-poor
  stretch 198-241). The scans do not depend on the map (the simulator draws the survey
  noise last), so both maps see the same recording.
- refine: the per-scan map registration (`algorithms.map_registration`) and the pose-graph
  smoother (`algorithms.pose_smoother`) after MCL, side by side with MCL in the same run,
  for both maps; plus the registration started at the truth (what the map error alone
  leaves).

Virtual scans are classified once with all thinned points (n_points=0) and cached in
--cache; the 100/300/1,000-point scans are drawn from them exactly as
`virtual_scan.virtual_scan` draws them (same per-scan seed), so the 100-point runs are those
of `refpath run mcl`. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np


def _downsample(thinned: np.ndarray, n_wall: int, n_points: int, seed: int, index: int) -> np.ndarray:
    """The virtual scan `virtual_scan.virtual_scan` makes with n_points from its thinned points:
    its per-scan generator first permutes the n_wall wall points (thinning), then draws."""
    rng = np.random.default_rng([int(seed), int(index)])
    rng.permutation(int(n_wall))
    if n_points and len(thinned) > n_points:
        return thinned[np.sort(rng.choice(len(thinned), n_points, replace=False))]
    return thinned


def _load_or_extract(ds, poses, cache: Path, seed: int = 0):
    from backend.algorithms import virtual_scan

    f = cache / f"virtual_scans_all_s{seed}.npz"
    if f.exists():
        z = np.load(f)
        pts, off, nw = z["points"], z["offsets"], z["n_wall"]
        return [pts[off[i]:off[i + 1]] for i in range(len(off) - 1)], nw, None
    cfg = virtual_scan.VirtualScanConfig(n_points=0, seed=seed)
    t = time.process_time()
    vs = virtual_scan.extract_virtual_scans(ds.scans, poses[:, 3:5], cfg)
    cpu = time.process_time() - t
    pts, off = vs.concatenated()
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(f, points=pts, offsets=off, n_wall=vs.n_wall_points)
    return vs.scans, vs.n_wall_points, cpu


def _load_or_extract_3d(ds, poses, cache: Path, cell: float = 0.2, cap: int = 1500, seed: int = 0):
    """Levelled wall points with heights per scan, one per 0.2 m voxel, at most `cap` (cached)."""
    from backend.algorithms import virtual_scan

    f = cache / f"wall_points_3d_s{seed}.npz"
    if f.exists():
        z = np.load(f)
        pts, off = z["points"], z["offsets"]
        return [pts[off[i]:off[i + 1]] for i in range(len(off) - 1)], None
    cfg = virtual_scan.VirtualScanConfig(seed=seed)
    t = time.process_time()
    out = [virtual_scan.wall_sample(virtual_scan.levelled_wall_points(ds.scans[i], poses[i, 3], poses[i, 4], cfg),
                                    cell, cap, seed, i) for i in range(len(poses))]
    cpu = time.process_time() - t
    off = np.concatenate([[0], np.cumsum([len(w) for w in out])]).astype(np.int64)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(f, points=np.concatenate(out), offsets=off)
    return out, cpu


def relevel(points3d, attitude_from, attitude_to):
    """Points levelled with one (roll, pitch) re-levelled with another (e.g. the true attitude)."""
    from backend.algorithms.geometry import rot_from_euler

    Ra = rot_from_euler(attitude_from[0], attitude_from[1], 0.0)
    Rb = rot_from_euler(attitude_to[0], attitude_to[1], 0.0)
    return (np.asarray(points3d, np.float64) @ Ra) @ Rb.T


def _rms(est: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> dict:
    from backend.algorithms.geometry import wrap_angle

    e = np.hypot(*(est[mask, :2] - truth[mask, :2]).T)
    y = np.abs(wrap_angle(est[mask, 2] - truth[mask, 2]))
    return {"pos_rms_m": float(np.sqrt(np.mean(e ** 2))), "pos_max_m": float(e.max()),
            "yaw_rms_deg": float(np.rad2deg(np.sqrt(np.mean(y ** 2)))), "yaw_max_deg": float(np.rad2deg(y.max()))}


def _median_of(runs: list[dict]) -> dict:
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--cache", default="/tmp/h3/cache")
    ap.add_argument("--part", default="floor,refine")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--particles", default="200,1000,5000")
    ap.add_argument("--points", default="100,300,1000")
    ap.add_argument("--floor-every", type=int, default=4, help="registrations from the truth on every k-th valid scan")
    a = ap.parse_args(argv)
    parts = set(a.part.split(","))

    from backend.algorithms import mcl, refmap
    from backend.algorithms.ranges import mask_from_ranges
    from backend.hardware.campus import campus_world
    from backend.store import resolve_dataset

    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name, parts=["scans", "odometry_gyro", "map", "truth"])
    n = ds.manifest.n_scans
    poses = ds.odometry_gyro.at_times(ds.scan_timestamps)
    truth = ds.truth.poses[:n][:, [0, 1, 5]]
    poor = ds.manifest.extra.get("landmark_poor", [198, 241])
    valid = ~mask_from_ranges([tuple(poor)], n)
    inc = mcl.odometry_increments(poses[:, [0, 1, 5]])
    out = {"dataset": name, "n_scans": n, "valid_scans": int(valid.sum()), "loadavg_start": os.getloadavg(),
           "utc_start": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

    world, _ = campus_world(survey_noise=0.0)
    exact = world.reference_map
    if not np.array_equal(exact.building_ids, ds.map.building_ids) or exact.segments.shape != ds.map.segments.shape:
        raise SystemExit("the exact map does not match the stored map's walls: not the built-in campus?")
    maps = {"surveyed": ds.map, "exact": exact}
    d = np.hypot(*(ds.map.segments[:, :2] - exact.segments[:, :2]).T)
    out["map_corner_error_m"] = {"rms": float(np.sqrt(np.mean(d ** 2))), "max": float(d.max())}
    fields = {k: refmap.distance_field(m.segments, building_ids=m.building_ids) for k, m in maps.items()}

    thinned, n_wall, cpu = _load_or_extract(ds, poses, Path(a.cache))
    if cpu is not None:
        out["virtual_scan_extraction_cpu_s"] = cpu
    out["thinned_points_per_scan_median"] = float(np.median([len(s) for s in thinned]))
    vs_of = {}

    def scans(k):
        if k not in vs_of:
            vs_of[k] = [_downsample(thinned[i], n_wall[i], k, 0, i).astype(np.float32) for i in range(n)]
        return vs_of[k]

    init = tuple(float(v) for v in np.asarray(ds.manifest.extra["start_pose"])[[0, 1, 5]])
    mcl_runs = {}  # (map, particles, points, seed) -> estimates

    def run(mname, particles, points, seed):
        key = (mname, particles, points, seed)
        if key not in mcl_runs:
            cfg = mcl.MclConfig(n_particles=particles, seed=seed, init_pose=init, keep_particles=False)
            t = time.process_time()
            r = mcl.run_mcl(scans(points), inc, fields[mname], cfg)
            mcl_runs[key] = (r, time.process_time() - t)
        return mcl_runs[key]

    if "floor" in parts:
        rows = []
        for mname in maps:
            for particles in (int(v) for v in a.particles.split(",")):
                for points in (int(v) for v in a.points.split(",")):
                    if particles * points > 1_000_000:
                        continue  # 5,000 particles x 1,000 points: minutes per run on this machine
                    per_seed, cpus = [], []
                    for seed in range(a.seeds):
                        r, c = run(mname, particles, points, seed)
                        per_seed.append(_rms(r.estimates, truth, valid))
                        cpus.append(c)
                    rows.append({"map": mname, "particles": particles, "points": points,
                                 "median": _median_of(per_seed), "per_seed": per_seed,
                                 "cpu_s_median": statistics.median(cpus)})
                    print(json.dumps(rows[-1]), flush=True)
        out["floor"] = rows

    if "refine" in parts:
        from backend.algorithms import map_registration, pose_smoother

        w3, cpu3 = _load_or_extract_3d(ds, poses, Path(a.cache))
        if cpu3 is not None:
            out["wall_points_3d_extraction_cpu_s"] = cpu3
        out["wall_points_3d_per_scan_median"] = float(np.median([len(w) for w in w3]))
        odo_cov = pose_smoother.odometry_covariances(inc)
        rows = []
        for mname, m in maps.items():
            per_seed = {k: [] for k in ("mcl", "registered_2d", "registered", "smoothed", "smoothed_fixed_noise",
                                        "smoothed_mcl")}
            cpus = {"register": [], "smooth": []}
            reg_ok, scales = [], []
            for seed in range(a.seeds):
                r, _ = run(mname, 200, 100, seed)
                if seed == 0:  # the registration of the (2D) thinned virtual scans, without the tilts
                    reg2 = map_registration.register_scans(thinned, r.estimates, m.segments)
                    per_seed["registered_2d"].append(_rms(reg2.poses, truth, valid))
                t = time.process_time()
                reg = map_registration.register_scans(w3, r.estimates, m.segments)
                cpus["register"].append(time.process_time() - t)
                t = time.process_time()
                smr = pose_smoother.smooth(reg.poses, reg.covariances, inc, odo_cov, ok=reg.ok, full=True)
                sm = smr.poses
                cpus["smooth"].append(time.process_time() - t)
                sm_fixed = pose_smoother.smooth(reg.poses, reg.covariances, inc, odo_cov, ok=reg.ok, adapt=0)
                per_seed["smoothed_fixed_noise"].append(_rms(sm_fixed, truth, valid))
                sm_mcl = pose_smoother.smooth(r.estimates, r.covariances, inc, odo_cov)
                per_seed["mcl"].append(_rms(r.estimates, truth, valid))
                per_seed["registered"].append(_rms(reg.poses, truth, valid))
                per_seed["smoothed"].append(_rms(sm, truth, valid))
                per_seed["smoothed_mcl"].append(_rms(sm_mcl, truth, valid))
                reg_ok.append(int(reg.ok[valid].sum()))
                scales.append(smr.noise_scales.tolist())
            row = {"map": mname, **{k: _median_of(v) for k, v in per_seed.items()},
                   "registered_ok_valid_scans": reg_ok, "smoother_noise_scales": scales, "cpu_s_median": {k: statistics.median(v) for k, v in cpus.items()}}
            rows.append(row)
            print(json.dumps(row), flush=True)
            # what the data leave at the true pose: 2D, with the tilts, and levelled with the true
            # attitude; on every --floor-every-th valid scan (CPU on the shared machine)
            sel = np.flatnonzero(valid)[::a.floor_every]
            ones = np.ones(len(sel), bool)
            floors = {"scans": len(sel)}
            reg = map_registration.register_scans([w3[i][:, :2] for i in sel], truth[sel], m.segments)
            floors["2d_from_truth"] = _rms(reg.poses, truth[sel], ones)
            reg = map_registration.register_scans([w3[i] for i in sel], truth[sel], m.segments)
            floors["tilt_from_truth"] = _rms(reg.poses, truth[sel], ones)
            att_t = ds.truth.poses[:n, 3:5]
            lv = [relevel(w3[i], poses[i, 3:5], att_t[i]) for i in sel]
            reg = map_registration.register_scans([w[:, :2] for w in lv], truth[sel], m.segments)
            floors["true_attitude_2d_from_truth"] = _rms(reg.poses, truth[sel], ones)
            rows.append({"map": mname, "floors": floors})
            print(json.dumps(rows[-1]), flush=True)
        out["refine"] = rows

    out["loadavg_end"] = os.getloadavg()
    out["utc_end"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
