"""The reference-path pipelines over a Dataset: virtual scans + MCL + supervision signals,
and the map-ICP validation. Shared by the CLI and the job kinds, so neither imports the other."""

from __future__ import annotations

import time

import numpy as np


def _scan_poses(stream, timestamps) -> np.ndarray:
    return stream.at_times(timestamps)


def start_pose(ds, start: str | None, global_start: bool):
    """(x, y, yaw) to start from, or None for global localisation, and where it came from."""
    if global_start:
        return None, "global"
    if start:
        try:
            v = [float(t) for t in start.split(",")]
        except ValueError:
            v = []
        if len(v) != 3:
            raise ValueError(f"--start {start!r}: expected x,y,yaw (metres, metres, degrees)")
        return (v[0], v[1], np.deg2rad(v[2])), "option"
    sp = ds.manifest.extra.get("start_pose")
    if sp is not None and len(sp) == 6:
        return (float(sp[0]), float(sp[1]), float(sp[5])), "manifest start_pose"
    if ds.truth is not None:
        p = ds.truth.poses[0]
        return (float(p[0]), float(p[1]), float(p[5])), "truth of scan 1"
    return None, "global (no start pose known)"


def run_mcl_on_dataset(ds, mcl_cfg, vs_cfg, sup_cfg, progress=None, n_scans: int | None = None,
                       keep_wall_points: bool = False):
    """Virtual scans, MCL, signals and suggestions of a Dataset; returns a dict of results.

    keep_wall_points: keep each scan's 3D wall sample too (for refine_reference)."""
    from ..algorithms import mcl, refmap, supervision, virtual_scan

    if ds.scans is None or ds.map is None:
        raise ValueError(f"dataset {ds.manifest.name!r}: MCL needs scans and a reference map")
    stream = ds.odometry_gyro if ds.odometry_gyro is not None else ds.odometry
    if stream is None:
        raise ValueError(f"dataset {ds.manifest.name!r}: MCL needs odometry_gyro (or odometry)")
    n = ds.manifest.n_scans if n_scans is None else min(int(n_scans), ds.manifest.n_scans)
    ts = ds.scan_timestamps[:n]
    poses = _scan_poses(stream, ts)

    class _Sub:  # the first n scans of the Scans collection
        def __init__(self, s):
            self.s = s

        def __len__(self):
            return n

        def __getitem__(self, i):
            return self.s[i]

        def classes_of(self, i):
            return self.s.classes_of(i)

    t0 = time.perf_counter()
    vs = virtual_scan.extract_virtual_scans(_Sub(ds.scans), poses[:, 3:5], vs_cfg,
                                            progress=(lambda k=1: progress(k)) if progress else None,
                                            wall_points=WALL_SAMPLE if keep_wall_points else None)
    t_vs = time.perf_counter() - t0
    t0 = time.perf_counter()
    field = refmap.distance_field(ds.map.segments, building_ids=ds.map.building_ids)
    t_field = time.perf_counter() - t0
    inc = mcl.odometry_increments(poses[:, [0, 1, 5]])
    res = mcl.run_mcl(vs.scans, inc, field, mcl_cfg, progress=(lambda k=1: progress(k)) if progress else None)
    signals = supervision.quality_signals(res)
    bad = supervision.bad_scans(signals, sup_cfg)
    suggested = supervision.suggest_invalid(signals, sup_cfg)
    return {"n": n, "virtual_scans": vs, "result": res, "signals": signals, "bad": bad, "suggested": suggested,
            "field": field, "timings": {"virtual_scans_s": t_vs, "distance_field_s": t_field,
                                        "filter_s": res.filter_seconds}}


WALL_SAMPLE = (0.2, 1500)  # m voxel, points at most: the wall points a scan's registration uses


def refine_reference(ds, out: dict, reg_cfg=None, noise=None, progress=None) -> dict:
    """The refined reference after MCL (`out` of run_mcl_on_dataset with keep_wall_points):
    every scan's wall points registered against the map from its MCL estimate (levelling
    error estimated too), then smoothed with the OdometryGyro increments (pose graph).
    Scans whose registration fails keep no absolute measurement: the smoother bridges them."""
    from ..algorithms import map_registration, mcl, pose_smoother

    vs = out["virtual_scans"]
    if vs.wall_points is None:
        raise ValueError("refine: the MCL run kept no wall points (run_mcl_on_dataset(keep_wall_points=True))")
    res, n = out["result"], out["n"]
    t0 = time.perf_counter()
    reg = map_registration.register_scans(vs.wall_points, res.estimates, ds.map.segments, reg_cfg,
                                          progress=progress)
    t_reg = time.perf_counter() - t0
    stream = ds.odometry_gyro if ds.odometry_gyro is not None else ds.odometry
    inc = mcl.odometry_increments(stream.at_times(ds.scan_timestamps[:n])[:, [0, 1, 5]])
    t0 = time.perf_counter()
    if reg.ok.any():
        sm = pose_smoother.smooth(reg.poses, reg.covariances, inc, pose_smoother.odometry_covariances(inc, noise),
                                  ok=reg.ok, noise=noise, full=True)
    else:  # nothing registered: smooth the MCL estimates instead
        sm = pose_smoother.smooth(res.estimates, res.covariances, inc, pose_smoother.odometry_covariances(inc, noise),
                                  noise=noise, full=True)
    return {"registrations": reg, "smoothed": sm,
            "timings": {"registration_s": t_reg, "smoother_s": time.perf_counter() - t0},
            "config": {"registration": reg.config, "odometry_noise": (noise or pose_smoother.OdometryNoise()).to_json(),
                       "wall_sample": list(WALL_SAMPLE)}}


def refined_arrays(ds, refined: dict) -> dict:
    """What an MCL artifact stores of a refinement, beside (not instead of) the MCL arrays:
    `refined_poses` (6-DoF, as `poses`) is what `refpath compare --reference refined` reads."""
    reg, sm = refined["registrations"], refined["smoothed"]
    return {"refined_poses": reference_trajectory(ds, sm.poses).poses, "refined_estimates": sm.poses,
            "refined_covariances": sm.covariances, "refined_gyro_bias": sm.bias,
            "registered_estimates": reg.poses, "registered_covariances": reg.covariances, "registered_ok": reg.ok,
            "registered_inliers": reg.n_inliers, "registered_residual_rms": reg.residual_rms,
            "registered_tilts": reg.tilts}


def truth_scores(ds, estimates: np.ndarray, valid_mask: np.ndarray) -> dict:
    """Position / yaw RMS of the estimates against the truth, over the valid scans and all."""
    from ..algorithms.metrics import paper_scores
    from ..algorithms.trajectory import Trajectory

    n = len(estimates)
    ref = ds.truth.subset(slice(0, n))
    poses = np.zeros((n, 6))
    poses[:, [0, 1, 5]] = estimates
    est = Trajectory(ref.timestamps, poses, indices=np.arange(n), name="mcl")
    out = {}
    for key, mask in (("", valid_mask), ("_all", np.ones(n, bool))):
        if not mask.any():
            continue
        s = paper_scores(ref, est, valid_mask=mask, align_method="none")
        out[f"position_rms_m{key}"] = s["rms_pos"]
        out[f"position_max_m{key}"] = s["max_pos"]
        out[f"yaw_rms_deg{key}"] = s["rms_yaw_deg"]
        out[f"yaw_max_deg{key}"] = s["max_yaw_deg"]
        if key == "":
            out["_e_pos"], out["_e_yaw"] = s["e_pos"], s["e_yaw"]
    return out


def reference_trajectory(ds, estimates: np.ndarray):
    """The MCL estimates (x, y, yaw) of the first scans as a 6-DoF trajectory: the reference
    is 2D, so z, roll and pitch come from the robot's own estimate (odometry+gyro)."""
    from ..algorithms.trajectory import Trajectory

    est = np.asarray(estimates, dtype=np.float64)
    n = len(est)
    stream = ds.odometry_gyro if ds.odometry_gyro is not None else ds.odometry
    poses = stream.at_times(ds.scan_timestamps[:n]) if stream is not None else np.zeros((n, 6))
    poses[:, [0, 1, 5]] = est
    return Trajectory(ds.scan_timestamps[:n], poses, indices=np.arange(n), name="mcl")


def trajectory_arrays(traj) -> dict:
    """What the trajectory routes read from an artifact: poses, timestamps, indices."""
    return {"poses": traj.poses, "timestamps": traj.timestamps,
            "indices": traj.indices if traj.indices is not None else np.arange(len(traj))}


def artifact_arrays(out: dict) -> dict:
    res, vs, sig = out["result"], out["virtual_scans"], out["signals"]
    from ..algorithms.ranges import mask_from_ranges

    vpts, voff = vs.concatenated()
    arrays = {
        "estimates": res.estimates, "covariances": res.covariances, "ess": res.ess,
        "n_particles": res.n_particles, "resampled": res.resampled, "beta": res.beta,
        "virtual_scans": vpts, "virtual_scan_offsets": voff, "n_wall_points": vs.n_wall_points,
        "suggested_invalid": mask_from_ranges(out["suggested"], out["n"]),
        **{f"signal_{k}": v for k, v in sig.items()},
        **{f"bad_{k}": v for k, v in out["bad"].items()},
    }
    if res.particles is not None:
        arrays.update(particles=res.particles, weights=res.weights, particle_offsets=res.particle_offsets)
    return arrays


MAP_ICP_VARIANTS = ("map", "metascan", "metascan-noground")


def run_map_icp_on_dataset(ds, estimates: np.ndarray, every: int = 1, variants=MAP_ICP_VARIANTS,
                           max_dist: float = 1.0, progress=None) -> tuple[dict, dict]:
    """Map ICP of every `every`-th scan, started at the MCL estimates (n, 3), for each variant.

    Returns (summary, arrays); `progress(variant, k)` is called per scan done."""
    from ..algorithms import map_icp as mi

    bad = [v for v in variants if v not in MAP_ICP_VARIANTS]
    if bad or not variants:
        raise ValueError(f"map ICP variants: unknown {bad or variants!r}; choose from {', '.join(MAP_ICP_VARIANTS)}")
    if every < 1:
        raise ValueError("map ICP: every must be at least 1")
    if ds.scans is None or ds.map is None:
        raise ValueError(f"dataset {ds.manifest.name!r}: map ICP needs scans and a map")
    est = np.asarray(estimates)
    sel = np.arange(0, len(est), every)
    stream = ds.odometry_gyro if ds.odometry_gyro is not None else ds.odometry
    init = _scan_poses(stream, ds.scan_timestamps[sel]) if stream is not None else np.zeros((len(sel), 6))
    init[:, [0, 1, 5]] = est[sel]
    scans = [ds.scans[int(i)] for i in sel]
    summary = {"n_scans": len(sel), "every": every, "variants": {}}
    arrays = {"scan_index": sel}
    m = ds.map
    for v in variants:
        cfg = mi.MapIcpConfig(max_dist=max_dist, remove_ground=(v == "metascan-noground"))
        fn = mi.map_icp if v == "map" else mi.metascan_map_icp
        advance = (lambda k=1, v=v: progress(v, k)) if progress else None
        r = fn(scans, init, m.segments, m.building_ids, m.building_heights, cfg, progress=advance)
        entry = {"covered": int(r.covered.sum()), "seconds": round(r.seconds, 2), "vs_mcl": mi.compare(est[sel], r.poses)}
        if ds.truth is not None:
            entry["vs_truth"] = mi.compare(ds.truth.poses[sel][:, [0, 1, 5]], r.poses)
        summary["variants"][v] = entry
        key = v.replace("-", "_")
        arrays.update({f"{key}_poses": r.poses, f"{key}_covered": r.covered, f"{key}_rmse": r.rmse})
    if ds.truth is not None:
        six = np.zeros((len(sel), 6))
        six[:, [0, 1, 5]] = est[sel]
        summary["mcl_vs_truth"] = mi.compare(ds.truth.poses[sel][:, [0, 1, 5]], six)
    return summary, arrays
