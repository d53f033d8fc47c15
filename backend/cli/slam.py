"""`refpath run slam DATASET --strategy ...` and `refpath register SOURCE TARGET`."""

from __future__ import annotations

import ast
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import typer

from ..pipelines.slam import ALL_STRATEGIES, result_arrays, run_slam_on_dataset
from ._common import err_console, fail, print_json, progress_bar, run_app, user_errors


def _parse_settings(items: list[str]) -> dict:
    """--set KEY=VALUE items as SlamConfig overrides (flat keys): KEY a setting's `section.key` or its
    flat name (`loops.loop_dist` or `loop_dist`), VALUE a Python literal, or else a plain string."""
    from ..algorithms.slam import SlamConfig

    out = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError):
            value = text.strip()
        try:
            out.update(SlamConfig.check_overrides({key.strip(): value}))
        except ValueError as e:
            raise ValueError(f"--set {e}") from None
    return out


def register(app: typer.Typer) -> None:
    @run_app.command("slam")
    def run_slam(
        dataset: str = typer.Argument(..., help="Dataset: a store name or a dataset folder."),
        strategy: str = typer.Option(..., "--strategy", help="|".join(ALL_STRATEGIES)),
        out: Path = typer.Option(None, "--out", help="Also write the trajectory (.txt/.tum TUM, .kitti, .csv)."),
        scans: int = typer.Option(None, "--scans", help="Only the first N scans."),
        odometry: str = typer.Option("auto", "--odometry", help="Start poses from: auto (the recorder's pose per scan, else gyro, else wheel, as present)|scan|gyro|wheel."),
        loop_dist: float = typer.Option(None, "--loop-dist", help="Loop closing distance, m (default 5 m for 3D)."),
        loop_2d: bool = typer.Option(None, "--loop-2d/--loop-3d", help="Loop distance in the plane or in 3D (paper: 3D)."),
        relax: str = typer.Option(None, "--relax", help="LUM: 'loop' (each detected loop, paper) or 'end' (once)."),
        method: str = typer.Option(None, "--method", help="ICP: 'point' (paper) or 'plane'."),
        settings: list[str] = typer.Option(None, "--set", help="A SLAM setting KEY=VALUE, KEY as section.key or "
                                           "its flat name (repeatable), e.g. --set deskew.deskew_sweep=0.0067 "
                                           "--set method=point."),
        run_id: str = typer.Option(None, "--run-id", help="Artifact name (default: strategy and UTC time)."),
        no_store: bool = typer.Option(False, "--no-store", help="Do not store the run as an artifact."),
        json_out: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    ) -> None:
        """Run a SLAM strategy or a baseline; store the run (poses, history, timings) as an artifact."""
        from ..store import resolve_dataset

        if strategy not in ALL_STRATEGIES:
            fail(f"--strategy {strategy!r}: choose one of {', '.join(ALL_STRATEGIES)}")
        if relax is not None and relax not in ("loop", "end"):
            fail(f"--relax {relax!r}: choose loop or end")
        if odometry not in ("auto", "scan", "gyro", "wheel"):
            fail(f"--odometry {odometry!r}: choose auto, scan, gyro or wheel")
        overrides = {k: v for k, v in {"loop_dist": loop_dist, "loop_2d": loop_2d, "relax": relax, "method": method}.items()
                     if v is not None}
        with user_errors():
            overrides = {**_parse_settings(settings or []), **overrides}
            store, name = resolve_dataset(dataset)
            ds = store.read_dataset(name)
            n = ds.manifest.n_scans if scans is None else min(scans, ds.manifest.n_scans)
            t0 = time.perf_counter()
            with progress_bar(f"{strategy} on {name}", n, enabled=not quiet) as advance:
                tr, res = run_slam_on_dataset(ds, strategy, n, odometry, progress=advance, **overrides)
            seconds = time.perf_counter() - t0
            written = None
            if out is not None:
                from ..formats.trajectories import write_trajectory

                written = str(write_trajectory(tr, out))
            summary = {"dataset": name, "strategy": strategy, "n_scans": len(tr), "seconds": round(seconds, 3),
                       "out": written}
            if res is not None:
                summary.update({
                    "edges": len(res.edges), "relaxations": len(res.relaxations),
                    "icp_seconds_median": float(np.median(res.timings["icp"][1:])) if len(tr) > 1 else 0.0,
                    "lum_seconds_total": float(res.timings["lum"].sum()),
                    "icp_fallbacks": int(res.icp_stats["fallback"].sum()),
                    "config": res.config})
                if res.notes:
                    summary["notes"] = res.notes
                    for note in res.notes:
                        err_console.print(f"note: {note}")
            if not no_store:
                rid = run_id or f"{strategy}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%S')}"
                # As the slam job stores it: a baseline is kind "baseline" (one row per method in compare and
                # report) and keeps its frame (GPS is in the map frame: no start-pose alignment by its own fix).
                meta = {k: v for k, v in summary.items() if k != "out"} | {"frame": tr.meta.get("frame", "odometry")}
                if res is not None:
                    meta["relaxation_log"] = res.relaxations
                kind = "baseline" if res is None else "slam"
                summary["run_id"], summary["kind"] = rid, kind
                summary["artifact"] = str(store.write_artifact(name, kind, rid, result_arrays(tr, res), meta))
        if json_out:
            print_json(summary)
        else:
            err_console.print(f"{strategy}: {len(tr)} scans in {seconds:.1f} s"
                              + (f", stored as {summary['run_id']}" if "run_id" in summary else "")
                              + (f", wrote {written}" if written else ""))

    @app.command("register")
    def register_cmd(
        source: Path = typer.Argument(..., help="Point cloud to move (uos, rts, xyz, ply, pcd, las/laz)."),
        target: Path = typer.Argument(..., help="Point cloud to register against."),
        max_dist: float = typer.Option(None, "--max-dist", help="Distance limit of the first (coarsest) stage, m (default 2)."),
        init: Path = typer.Option(None, "--init", help="Initial source->target transform: a trajectory file "
                                  "(one KITTI line = 3x4 row-major matrix, or TUM); its first pose."),
        voxel: float = typer.Option(None, "--voxel", help="Finest voxel reduction, m: stages finer than it use it instead (default: the schedule's last, 0.02)."),
        method: str = typer.Option("plane", "--method", help="'plane' (default: converges on real scans) or 'point' (Horn, the paper's)."),
        json_out: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout."),
    ) -> None:
        """Register SOURCE to TARGET with coarse-to-fine ICP; the transform maps SOURCE into TARGET's frame."""
        from ..algorithms import geometry, icp
        from ..formats.pointclouds import read_pointcloud

        if method not in ("point", "plane"):
            fail(f"--method {method!r}: choose point or plane")
        with user_errors():
            src = read_pointcloud(source)
            tgt = read_pointcloud(target)
            if len(src.points) == 0 or len(tgt.points) == 0:
                raise ValueError(f"{source if len(src.points) == 0 else target}: no points")
            T0 = np.eye(4)
            if init is not None:
                from ..formats.trajectories import read_trajectory

                T0 = geometry.pose_to_matrix(read_trajectory(init).poses[0])
            elif src.pose is not None and tgt.pose is not None:
                # Both files carry a pose (uos .pose): start from their relative pose, as 3DTK does.
                T0 = geometry.relative(geometry.pose_to_matrix(tgt.pose), geometry.pose_to_matrix(src.pose))
            t0 = time.perf_counter()
            res = icp.register(src.points, tgt.points, init=T0, max_dist=max_dist, voxel=voxel, method=method)
            seconds = time.perf_counter() - t0
        out = res.to_json()
        out["seconds"] = round(seconds, 3)
        out["stages"] = res.stages
        if json_out:
            print_json(out)
        else:
            T = np.asarray(out["transform"])
            err_console.print(f"{'converged' if res.converged else 'NOT converged'} after {res.iterations} iterations, "
                              f"{res.pairs} pairs, rmse {res.rmse:.4f} m")
            typer.echo("\n".join(" ".join(f"{v:.9f}" for v in row) for row in T))
