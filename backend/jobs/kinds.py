"""The built-in job kinds. Each is a small function over the pipeline code of the
other packages: it reads a dataset, calls the pipeline with a progress callback,
and records what it made (artifacts in the store, rows in the database)."""

from __future__ import annotations

import os
import time
from dataclasses import fields
from typing import Literal

from pydantic import BaseModel, Field, field_validator

from ..pipelines.reference import MCL_DEFAULTS as D
from ..pipelines.reference import MclOptions, parse_xy_yaw
from ..pipelines.slam import ALL_STRATEGIES
from .registry import job_kind
from .results import dataset_row, load_trajectory, register_dataset_parts, save_trajectory

METRIC_VERSION = "paper2008-v2"  # bump when the scoring changes: scores are then recomputed
# v2: aligned by the dataset's known start pose (v1: the reference's first estimate)


# --- selftest -------------------------------------------------------------------------------

class SelftestParams(BaseModel):
    seconds: float = Field(0.0, ge=0, le=3600, description="hold the worker this long, reporting progress")
    fail: bool = Field(False, description="end with an error (to check failure reporting)")


@job_kind("selftest", SelftestParams, needs_dataset=False)
def selftest(ctx, p: SelftestParams) -> dict:
    """Check that a worker reaches the database and the store (optionally holding it for a while)."""
    import sqlalchemy as sa

    with ctx.sessions() as db:
        db.execute(sa.text("select 1"))
    names = ctx.store.names() if os.path.isdir(str(ctx.settings.datasets_dir)) else []
    t0 = time.monotonic()
    while (elapsed := time.monotonic() - t0) < p.seconds:
        ctx.progress(elapsed / p.seconds, f"holding {elapsed:.1f}/{p.seconds:.1f} s")
        time.sleep(min(0.1, p.seconds))
    if p.fail:
        raise ValueError("selftest asked to fail")
    from .worker import worker_name

    return {"worker": worker_name(), "pid": os.getpid(), "datasets_seen": len(names)}


# --- datasets -------------------------------------------------------------------------------

class ImportParams(BaseModel):
    format: Literal["carmen", "rosbag", "uos", "rts", "map"]
    path: str = Field(description="file or folder on the workers' file system")
    name: str = Field(description="dataset name in the store")
    crs: str | None = None
    offset: tuple[float, float] | None = None
    map_path: str | None = None
    overwrite: bool = False


@job_kind("import", ImportParams, needs_dataset=False)
def import_(ctx, p: ImportParams) -> dict:
    """Import recorded files into the store (as `refpath import`)."""
    from ..importers import import_dataset

    ds = import_dataset(p.format, p.path, p.name, crs=p.crs, offset=p.offset, map_path=p.map_path,
                        progress=ctx.callback("reading", 0.0, 0.9))
    ctx.progress(0.9, "writing the dataset", force=True)
    ctx.store.write_dataset(ds, overwrite=p.overwrite)
    return _register(ctx, p.name)


class SimulateParams(BaseModel):
    world: Literal["campus", "campus-mini"] = "campus-mini"
    seed: int = 0
    n_scans: int | None = Field(None, ge=1)
    name: str | None = Field(None, description="dataset name (default: the world's)")
    overwrite: bool = False
    profile: Literal["realistic", "realistic-host-stamped", "ideal"] = Field(
        "realistic", description="the real robot's error sources (with the paper's synchronised recorder, or a "
        "host-stamped one), or none")
    without: list[Literal["range", "calibration", "timing", "motion", "surfaces", "dynamics"]] = Field(
        default_factory=list, description="sources of the realistic profile to switch off")


@job_kind("simulate", SimulateParams, needs_dataset=False)
def simulate(ctx, p: SimulateParams) -> dict:
    """Simulate the robot in a built-in world and store the dataset."""
    from ..hardware.realism import profile
    from ..hardware.simulate import SimulationConfig
    from ..hardware.simulate import simulate as run

    config = SimulationConfig(realism=profile(p.profile, tuple(p.without)))
    ds = run(p.world, seed=p.seed, n_scans=p.n_scans, progress=ctx.callback("scan", 0.0, 0.9), name=p.name,
             config=config)
    ctx.progress(0.9, "writing the dataset", force=True)
    ctx.store.write_dataset(ds, overwrite=p.overwrite)
    return _register(ctx, ds.manifest.name)


def _register(ctx, name: str) -> dict:
    with ctx.sessions() as db:
        row = dataset_row(db, ctx.store, name)
        traj_ids = register_dataset_parts(db, ctx.store, row)
        db.commit()
        return {"dataset": name, "dataset_id": row.id, "n_scans": row.n_scans, "trajectory_ids": traj_ids}


# --- pipelines ------------------------------------------------------------------------------

class SlamParams(BaseModel):
    dataset: str
    strategy: Literal[ALL_STRATEGIES]  # type: ignore[valid-type]
    n_scans: int | None = Field(None, ge=1, description="only the first N scans")
    odometry: Literal["auto", "scan", "gyro", "wheel"] = "auto"
    run_id: str | None = None
    overrides: dict = Field(default_factory=dict,
                            description="SLAM settings by section.key or flat name, e.g. loops.loop_dist, relax, method")

    @field_validator("overrides")
    @classmethod
    def _known_settings(cls, v: dict) -> dict:
        from ..algorithms.slam import SlamConfig

        SlamConfig.check_overrides(v)  # a bad field is refused at submission, not when the job runs
        return v


@job_kind("slam", SlamParams)
def slam(ctx, p: SlamParams) -> dict:
    """Run one SLAM strategy (or baseline) on a dataset; store its trajectory."""
    from ..pipelines.slam import result_arrays, run_slam_on_dataset

    ds = ctx.store.read_dataset(p.dataset)
    ctx.progress(0.02, "dataset loaded", force=True)
    tr, res = run_slam_on_dataset(ds, p.strategy, p.n_scans, p.odometry, progress=ctx.callback(p.strategy, 0.02, 0.95),
                                  **p.overrides)
    run_id = p.run_id or f"{p.strategy}-job{ctx.job_id}"
    kind = "baseline" if res is None else "slam"
    arrays = {k: v for k, v in result_arrays(tr, res).items() if k not in ("poses", "timestamps", "indices")}
    with ctx.sessions() as db:
        row = dataset_row(db, ctx.store, p.dataset)
        t = save_trajectory(db, ctx.store, row, kind, p.strategy, run_id, tr, arrays,
                            {"strategy": p.strategy, "n_scans": len(tr), "frame": tr.meta.get("frame", "odometry"),
                             **({"config": res.config, "notes": res.notes} if res else {})},
                            job_id=ctx.job_id)
        db.commit()
        out = {"trajectory_id": t.id, "run_id": run_id, "kind": kind, "n_poses": len(tr)}
        return {**out, "notes": res.notes} if res is not None and res.notes else out


# The score kind registers in scoring.py (which reads METRIC_VERSION from here).

__all__ = ["METRIC_VERSION", "load_trajectory"]


class MclParams(BaseModel):
    """The CLI's options of `refpath run mcl`, with the same defaults (pipelines.reference.MclOptions)."""

    dataset: str
    particles: int = Field(D.particles, ge=1, description="the paper: 200")
    sigma: float = Field(D.sigma, gt=0, description="sensor model sigma, m (the paper: 0.30)")
    seed: int = D.seed
    points: int = Field(D.points, ge=1, description="points per virtual 2D scan")
    start: str | None = Field(D.start, description="start pose 'x,y,yaw' (m, m, deg); default: the dataset's "
                                                    "start pose (manifest or truth)")
    global_start: bool = Field(D.global_start, description="global localisation from an unknown start")
    global_particles: int = Field(D.global_particles, ge=1, description="particles of the global phase")
    kld: bool = Field(D.kld, description="KLD-adaptive particle count")
    true_classes: bool = Field(D.true_classes, description="simulated data: the stored point classes instead of "
                                                          "classifying (an upper bound)")
    n_scans: int | None = Field(D.n_scans, ge=1)
    keep_particles: bool = D.keep_particles
    refine: bool = Field(D.refine, description="also the refined reference: wall points registered against the map, "
                                              "smoothed with the OdometryGyro; stored as refined_poses and as a "
                                              "reference run of its own (<run_id>-refined) to annotate and release")
    max_predicted_sigma: float | None = Field(D.max_predicted_sigma, gt=0, description="suggest scans invalid whose "
                                              "predicted position error exceeds this, m (null: off)")
    compensate_sweep: bool = Field(D.compensate_sweep, description="turn each point back by its beam's delay after "
                                   "its line's instant (the rotating unit's line sweep, where the dataset knows it)")
    heading_check: bool = Field(D.heading_check, description="measure the scanner's yaw offset on straight stretches "
                                "of the track and take it out of the reference")
    run_id: str | None = None

    @field_validator("start")
    @classmethod
    def _start_pose(cls, v: str | None) -> str | None:
        if v:
            parse_xy_yaw(v, "start")  # a bad pose is refused at submission, not when the job runs
        return v

    def options(self) -> MclOptions:
        return MclOptions(**self.model_dump(include={f.name for f in fields(MclOptions)}))


@job_kind("mcl", MclParams)
def mcl(ctx, p: MclParams) -> dict:
    """The reference path: MCL of virtual 2D scans against the map, with supervision signals."""

    from ..pipelines.reference import (
        artifact_arrays,
        error_arrays,
        reference_trajectory,
        refined_arrays,
        run_mcl,
    )

    opts = p.options()
    ds = ctx.store.read_dataset(p.dataset, parts=["scans", "odometry", "odometry_gyro", "map", "truth"])
    n = opts.scans(ds)
    done = [0]
    steps = opts.steps(ds)
    what = "virtual scans + MCL" + (" + refinement" if p.refine else "")

    def advance(k=1):
        done[0] += k
        ctx.progress(0.02 + 0.93 * done[0] / steps, f"{what} {done[0]}/{steps}")

    out = run_mcl(ds, opts, progress=advance)
    refined, init_src, vcfg = out["refined"], out["start"], out["virtual_scan_config"]
    traj = reference_trajectory(ds, out["result"].estimates)
    run_id = p.run_id or f"mcl-job{ctx.job_id}"
    suggested = [list(r) for r in out["suggested"]]
    meta = {"method": "mcl", "start": init_src, "suggested_invalid": suggested,
            "suggested_causes": out.get("suggested_causes"), "mcl_config": out["result"].config,
            "virtual_scan_config": vcfg.to_json(), "signal_names": list(out["signals"]),
            "timings": out["timings"]}
    arrays = artifact_arrays(out)
    if refined is not None:
        arrays.update(refined_arrays(ds, refined))
        meta.update(refine_config=refined["config"], refine_timings=refined["timings"],
                    registered_scans=int(refined["registrations"].ok.sum()))
    with ctx.sessions() as db:
        row = dataset_row(db, ctx.store, p.dataset)
        t = save_trajectory(db, ctx.store, row, "mcl", "mcl", run_id, traj, arrays, meta, job_id=ctx.job_id)
        t.kind = "reference"  # what supervisors annotate; the artifact stays under mcl/<run_id>
        out_ids = {"trajectory_id": t.id, "run_id": run_id}
        if refined is not None:
            # The refined path as a reference run of its own, with the same virtual scans, particles
            # and signals: supervisors can annotate it and release the mask that scores cite.
            rtraj = reference_trajectory(ds, refined["smoothed"].poses)
            rmeta = {**meta, "method": "mcl-refined", "refined_of": run_id}
            t2 = save_trajectory(db, ctx.store, row, "mcl", "mcl-refined", f"{run_id}-refined", rtraj,
                                 {**artifact_arrays(out), **error_arrays(refined["error"])}, rmeta,
                                 job_id=ctx.job_id)  # its predicted error is the refined path's
            t2.kind = "reference"
            out_ids.update(refined_trajectory_id=t2.id, refined_run_id=f"{run_id}-refined")
        db.commit()
        return {**out_ids, "n_poses": n, "suggested_invalid": suggested}


class ReportParams(BaseModel):
    dataset: str
    wrap_yaw: bool = True
    reference: Literal["mcl", "refined"] = Field("mcl", description="the MCL estimates or the refined poses of "
                                                "`run mcl --refine` as the MCL reference")
    factor: float = Field(10.0, gt=0, description="resolvable: a method's error >= factor x the reference's "
                                                 "predicted error over the same scans (the paper: 10)")


@job_kind("report", ReportParams)
def report(ctx, p: ReportParams) -> dict:
    """The paper's tables and figures of a dataset's runs, written under the artifacts folder."""
    from pathlib import Path

    from ..formats.report_files import write_report
    from ..runs import build_report

    rep = build_report(p.dataset, wrap_yaw=p.wrap_yaw, store=ctx.store, reference=p.reference, factor=p.factor,
                       progress=lambda msg: ctx.progress(0.3, str(msg)[:200]))
    out = Path(ctx.settings.artifacts_dir) / "reports" / p.dataset / f"job{ctx.job_id}"
    ctx.progress(0.8, "writing tables and figures", force=True)
    files = write_report(rep, out)
    return {"folder": str(out), "files": sorted(str(Path(f).relative_to(out)) for f in files)}


class MapIcpParams(BaseModel):
    dataset: str
    trajectory_id: int | None = Field(None, description="the MCL reference run to validate (default: the latest)")
    every: int = Field(1, ge=1, description="only every k-th scan (the metascan then holds those)")
    variants: list[Literal["map", "metascan", "metascan-noground"]] = Field(
        default_factory=lambda: ["map", "metascan", "metascan-noground"])
    max_dist: float = Field(1.0, gt=0, description="ICP distance limit, m")
    run_id: str | None = None


@job_kind("map-icp", MapIcpParams)
def map_icp(ctx, p: MapIcpParams) -> dict:
    """Validate an MCL reference with 3D map ICP against the extruded map (the journal's Tables III/IV)."""
    import sqlalchemy as sa

    from ..db.models import TrajectoryRow
    from ..pipelines.reference import run_map_icp_on_dataset

    with ctx.sessions() as db:
        row = dataset_row(db, ctx.store, p.dataset)
        q = sa.select(TrajectoryRow).where(TrajectoryRow.dataset_id == row.id, TrajectoryRow.method == "mcl")
        if p.trajectory_id is not None:
            q = q.where(TrajectoryRow.id == p.trajectory_id)
        ref = db.scalar(q.order_by(TrajectoryRow.id.desc()).limit(1))
        if ref is None:
            raise ValueError(f"dataset {p.dataset!r} has no MCL reference run"
                             + (f" with id {p.trajectory_id}" if p.trajectory_id is not None else "") + ": run mcl first")
        mcl_kind, mcl_run = ref.artifact_path.split("/", 1)
        ref_id = ref.id
    arrays, _ = ctx.store.read_artifact(p.dataset, mcl_kind, mcl_run, keys=["estimates"])
    ds = ctx.store.read_dataset(p.dataset, parts=["scans", "odometry", "odometry_gyro", "map", "truth"])
    ctx.progress(0.02, "dataset loaded", force=True)
    total = len(range(0, len(arrays["estimates"]), p.every)) * len(p.variants)
    done = [0]

    def advance(variant, k=1):
        done[0] += k
        ctx.progress(0.02 + 0.95 * done[0] / max(total, 1), f"{variant} map ICP {done[0]}/{total}")

    summary, out = run_map_icp_on_dataset(ds, arrays["estimates"], p.every, tuple(p.variants), p.max_dist,
                                          progress=advance)
    run_id = p.run_id or f"map-icp-job{ctx.job_id}"
    summary.update(dataset=p.dataset, mcl_run=mcl_run, reference_trajectory_id=ref_id, run_id=run_id)
    ctx.store.write_artifact(p.dataset, "map-icp", run_id, out, dict(summary), overwrite=True)
    return summary
