"""`refpath run mcl DATASET` (the reference path) and `refpath run map-icp DATASET`."""

from __future__ import annotations

import time
from datetime import UTC, datetime

import numpy as np
import typer

from ._common import err_console, fail, print_json, progress_bar, run_app, user_errors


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


def run_mcl_on_dataset(ds, mcl_cfg, vs_cfg, sup_cfg, progress=None, n_scans: int | None = None):
    """Virtual scans, MCL, signals and suggestions of a Dataset; returns a dict of results."""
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
                                            progress=(lambda k=1: progress(k)) if progress else None)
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


def register(app: typer.Typer) -> None:
    @run_app.command("mcl")
    def run_mcl_cmd(
        dataset: str = typer.Argument(..., help="Dataset: a store name or a dataset folder."),
        particles: int = typer.Option(200, "--particles", help="Particles (the paper: 200)."),
        sigma: float = typer.Option(0.30, "--sigma", help="Sensor model sigma, m (the paper: 0.30)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the filter and the downsampling."),
        points: int = typer.Option(100, "--points", help="Points per virtual 2D scan."),
        start: str = typer.Option(None, "--start", help="Start pose x,y,yaw (m, m, deg); default: the dataset's "
                                  "start pose (manifest or truth)."),
        global_start: bool = typer.Option(False, "--global", help="Global localisation from an unknown start."),
        global_particles: int = typer.Option(30000, "--global-particles", help="Particles of the global phase."),
        kld: bool = typer.Option(False, "--kld", help="KLD-adaptive particle count."),
        true_classes: bool = typer.Option(False, "--true-classes", help="Simulated data: take the stored point "
                                          "classes instead of classifying (an upper bound)."),
        scans: int = typer.Option(None, "--scans", help="Only the first N scans."),
        no_particles: bool = typer.Option(False, "--no-particles", help="Do not keep the particle sets."),
        run_id: str = typer.Option(None, "--run-id", help="Artifact name (default: mcl, seed and UTC time)."),
        no_store: bool = typer.Option(False, "--no-store", help="Do not store the run as an artifact."),
        json_out: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    ) -> None:
        """Reference path: MCL of virtual 2D scans against the map, supervision signals and suggested
        invalid ranges; stores estimates, particles, virtual scans and signals as an artifact."""
        from ..algorithms import mcl, supervision, virtual_scan
        from ..algorithms.ranges import mask_from_ranges
        from ..store import resolve_dataset

        if particles < 1:
            fail("--particles must be at least 1")
        if sigma <= 0:
            fail("--sigma must be positive")
        if points < 1:
            fail("--points must be at least 1")
        with user_errors():
            store, name = resolve_dataset(dataset)
            ds = store.read_dataset(name, parts=["scans", "odometry", "odometry_gyro", "map", "truth"])
            init, init_src = start_pose(ds, start, global_start)
            mcfg = mcl.MclConfig(n_particles=particles, sigma=sigma, seed=seed, init_pose=init, kld=kld,
                                 global_particles=global_particles, keep_particles=not no_particles)
            vcfg = virtual_scan.VirtualScanConfig(n_points=points, seed=seed, use_true_classes=true_classes)
            scfg = supervision.SupervisionConfig()
            n = ds.manifest.n_scans if scans is None else min(scans, ds.manifest.n_scans)
            with progress_bar(f"virtual scans + MCL on {name}", 2 * n, enabled=not quiet) as advance:
                out = run_mcl_on_dataset(ds, mcfg, vcfg, scfg, progress=advance, n_scans=n)
            sugg = out["suggested"]
            inval = mask_from_ranges(sugg, n)
            summary = {
                "dataset": name, "n_scans": n, "particles": particles, "sigma": sigma, "seed": seed,
                "start": init_src, "suggested_invalid": [list(r) for r in sugg],
                "n_suggested_invalid": int(inval.sum()),
                "timings": {k: round(v, 3) for k, v in out["timings"].items()},
                "mean_landmarks": float(np.mean(out["signals"]["landmarks"])),
            }
            if ds.truth is not None:
                sc = truth_scores(ds, out["result"].estimates, ~inval)
                summary.update({k: v for k, v in sc.items() if not k.startswith("_")})
                poor = ds.manifest.extra.get("landmark_poor")
                if poor:
                    designed = mask_from_ranges([tuple(poor)], n) if poor[1] <= n else None
                    if designed is not None:
                        summary["designed_invalid"] = list(poor)
                        summary["designed_covered"] = float(np.mean(inval[designed]))
                        summary["flagged_outside_designed"] = float(np.mean(inval[~designed]))
                        sc2 = truth_scores(ds, out["result"].estimates, ~designed)
                        summary["position_rms_m_outside_designed"] = sc2.get("position_rms_m")
                        summary["yaw_rms_deg_outside_designed"] = sc2.get("yaw_rms_deg")
            if not no_store:
                rid = run_id or f"mcl-s{seed}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%S')}"
                meta = {**summary, "created": datetime.now(UTC).isoformat(timespec="seconds"),
                        "mcl_config": out["result"].config, "virtual_scan_config": vcfg.to_json(),
                        "supervision_config": scfg.to_json(), "signal_names": list(out["signals"])}
                summary["run_id"] = rid
                summary["artifact"] = str(store.write_artifact(name, "mcl", rid, artifact_arrays(out), meta))
        if json_out:
            print_json(summary)
        else:
            msg = f"MCL on {name}: {n} scans, suggested invalid {sugg or 'none'}"
            if "position_rms_m" in summary:
                msg += f"; vs truth outside them: {summary['position_rms_m']:.3f} m, {summary['yaw_rms_deg']:.2f} deg"
            if "run_id" in summary:
                msg += f"; stored as {summary['run_id']}"
            err_console.print(msg)

    @run_app.command("map-icp")
    def run_map_icp_cmd(
        dataset: str = typer.Argument(..., help="Dataset: a store name or a dataset folder."),
        mcl_run: str = typer.Option(None, "--mcl-run", help="MCL artifact to start from (default: the latest)."),
        every: int = typer.Option(1, "--every", help="Only every k-th scan (the metascan then holds those)."),
        variants: str = typer.Option("map,metascan,metascan-noground", "--variants",
                                     help="Comma list of map, metascan, metascan-noground."),
        max_dist: float = typer.Option(1.0, "--max-dist", help="ICP distance limit, m."),
        run_id: str = typer.Option(None, "--run-id", help="Artifact name (default: map-icp and UTC time)."),
        no_store: bool = typer.Option(False, "--no-store", help="Do not store the run as an artifact."),
        json_out: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    ) -> None:
        """Validate an MCL reference with 3D map ICP (the journal's Tables III/IV): scans against the
        extruded map, metascan map ICP, and metascan map ICP without ground points."""
        from ..algorithms import map_icp as mi
        from ..store import resolve_dataset

        chosen = [v.strip() for v in variants.split(",") if v.strip()]
        bad = [v for v in chosen if v not in ("map", "metascan", "metascan-noground")]
        if bad or not chosen:
            fail(f"--variants: unknown {bad or variants!r}; choose from map, metascan, metascan-noground")
        if every < 1:
            fail("--every must be at least 1")
        with user_errors():
            store, name = resolve_dataset(dataset)
            runs = store.list_artifacts(name, "mcl") if store.exists(name) else []
            if mcl_run is None:
                if not runs:
                    raise ValueError(f"dataset {name!r} has no MCL run: run `refpath run mcl {dataset}` first")
                mcl_run = max(runs, key=lambda r: ((r.get("meta") or {}).get("created", ""), r["run_id"]))["run_id"]
            arrays, _ = store.read_artifact(name, "mcl", mcl_run, keys=["estimates"])
            est = np.asarray(arrays["estimates"])
            ds = store.read_dataset(name, parts=["scans", "odometry", "odometry_gyro", "map", "truth"])
            if ds.scans is None or ds.map is None:
                raise ValueError(f"dataset {name!r}: map ICP needs scans and a map")
            n = len(est)
            sel = np.arange(0, n, every)
            stream = ds.odometry_gyro if ds.odometry_gyro is not None else ds.odometry
            init = _scan_poses(stream, ds.scan_timestamps[sel]) if stream is not None else np.zeros((len(sel), 6))
            init[:, [0, 1, 5]] = est[sel]
            scans = [ds.scans[int(i)] for i in sel]
            summary = {"dataset": name, "mcl_run": mcl_run, "n_scans": len(sel), "every": every, "variants": {}}
            out_arrays = {"scan_index": sel}
            m = ds.map
            for v in chosen:
                cfg = mi.MapIcpConfig(max_dist=max_dist, remove_ground=(v == "metascan-noground"))
                fn = mi.map_icp if v == "map" else mi.metascan_map_icp
                with progress_bar(f"{v} map ICP on {name}", len(sel), enabled=not quiet) as advance:
                    r = fn(scans, init, m.segments, m.building_ids, m.building_heights, cfg, progress=advance)
                entry = {"covered": int(r.covered.sum()), "seconds": round(r.seconds, 2),
                         "vs_mcl": mi.compare(est[sel], r.poses)}
                if ds.truth is not None:
                    entry["vs_truth"] = mi.compare(ds.truth.poses[sel][:, [0, 1, 5]], r.poses)
                summary["variants"][v] = entry
                key = v.replace("-", "_")
                out_arrays.update({f"{key}_poses": r.poses, f"{key}_covered": r.covered, f"{key}_rmse": r.rmse})
            if ds.truth is not None:
                six = np.zeros((len(sel), 6))
                six[:, [0, 1, 5]] = est[sel]
                summary["mcl_vs_truth"] = mi.compare(ds.truth.poses[sel][:, [0, 1, 5]], six)
            if not no_store:
                rid = run_id or f"map-icp-{datetime.now(UTC).strftime('%Y%m%dT%H%M%S')}"
                summary["run_id"] = rid
                summary["artifact"] = str(store.write_artifact(name, "map-icp", rid, out_arrays, dict(summary)))
        if json_out:
            print_json(summary)
        else:
            for v, e in summary["variants"].items():
                s = e["vs_mcl"]
                err_console.print(f"{v}: {e['covered']} scans, vs MCL sigma {s['sigma_m']:.3f} m, "
                                  f"max {s['max_m']:.3f} m, yaw {s['sigma_yaw_deg']:.2f} deg")
