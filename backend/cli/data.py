"""`refpath import`, `refpath datasets`, `refpath export`: files in and out of the store."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np
import typer

from ._common import err_console, parse_ranges, print_json, user_errors

TRAJECTORIES = ("truth", "odometry", "odometry_gyro")
# What the robot itself had, best first: a scan export by default carries these as the
# initial poses (3DTK's slam6D starts from them), never the truth, which is the answer.
ROBOT_TRAJECTORIES = ("odometry_gyro", "odometry")


@contextmanager
def _progress(description: str, enabled: bool = True):
    """Yields `update(done, total)`; a rich bar on stderr that appears once the total is known."""
    if not enabled:
        yield lambda done, total: None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=err_console, transient=True) as p:
        task = p.add_task(description, total=None)
        yield lambda done, total: p.update(task, completed=done, total=total)


def _summary(d: dict) -> dict:
    prov = d.get("provenance", {})
    return {"name": d["name"], "n_scans": d["n_scans"], "sensors": d["sensors"], "simulated": d["simulated"],
            "scan_kind": d.get("scan_kind"), "crs": d["crs"], "offset": d["offset"],
            "source": prov.get("source") or prov.get("world") or prov.get("command"),
            "format": prov.get("format"), "created": prov.get("imported") or prov.get("created"),
            "n_points": d.get("n_points"), "n_segments": d.get("n_segments"), "bytes": d.get("bytes"),
            "n_artifacts": len(d.get("artifacts", []))}


def _parse_scan_ranges(text: str, n: int) -> np.ndarray:
    """'1-10,20,30-40' (1-based, inclusive) -> sorted 0-based indices."""
    from ..algorithms.ranges import mask_from_ranges

    return np.flatnonzero(mask_from_ranges(parse_ranges(text, "--scans"), n))


def _pick_trajectory(ds, which: str | None, required: bool = True, default=TRAJECTORIES):
    if which is not None:
        if which not in TRAJECTORIES:
            raise ValueError(f"--trajectory must be one of {', '.join(TRAJECTORIES)}, not {which!r}")
        t = getattr(ds, which)
        if t is None:
            raise ValueError(f"dataset {ds.manifest.name!r} has no {which} trajectory "
                             f"(it has: {', '.join(ds.present_parts()) or 'nothing'})")
        return which, t
    for name in default:
        if getattr(ds, name) is not None:
            return name, getattr(ds, name)
    if required:
        extra = " (--trajectory truth uses the truth)" if ds.truth is not None else ""
        raise ValueError(f"dataset {ds.manifest.name!r} has no trajectory ({', '.join(default)}){extra}")
    return None, None


def _poses_at_scans(ds, traj):
    """(n, 6) poses of a trajectory at the dataset's scan times (exact when it has one per scan)."""
    from ..algorithms.trajectory import Trajectory

    n = ds.manifest.n_scans
    if traj.indices is not None and len(traj) == n and np.array_equal(traj.indices, np.arange(n)) or traj.indices is None and len(traj) == n and np.array_equal(traj.timestamps, ds.scan_timestamps):
        poses = traj.poses
    else:
        # streams may repeat a timestamp (aces: once); interpolation needs strictly increasing times
        keep = np.concatenate([np.diff(traj.timestamps) > 0, [True]]) if len(traj) else np.zeros(0, bool)
        if len(traj) and not np.all(np.diff(traj.timestamps[keep]) > 0):
            raise ValueError(f"trajectory {traj.name!r}: timestamps are not in time order")
        poses = traj.subset(keep).at_times(ds.scan_timestamps)
    return Trajectory(ds.scan_timestamps, poses, indices=np.arange(n), name=traj.name, meta={})


def register(app: typer.Typer) -> None:
    @app.command("import")
    def import_(
        fmt: str = typer.Argument(..., metavar="FORMAT", help="carmen | rosbag | uos | rts | map"),
        path: Path = typer.Argument(..., help="the log, bag, scan folder or map file"),
        name: str = typer.Option(..., "--name", help="dataset name in the store"),
        crs: str | None = typer.Option(None, "--crs", help="map frame CRS, e.g. EPSG:31467"),
        offset: tuple[float, float] | None = typer.Option(None, "--offset", metavar="E N",
                                                             help="easting northing subtracted in the map frame"),
        map_file: Path | None = typer.Option(None, "--map", help="attach a reference map file"),
        map_format: str | None = typer.Option(None, "--map-format", help="osm | geojson | dxf | segments | csv"),
        max_range: float | None = typer.Option(None, "--max-range", help="carmen: drop readings at or beyond (m)"),
        scan_topic: str | None = typer.Option(None, "--scan-topic", help="rosbag: PointCloud2/LaserScan topic"),
        odom_topic: str | None = typer.Option(None, "--odom-topic", help="rosbag: Odometry topic"),
        imu_topic: str | None = typer.Option(None, "--imu-topic", help="rosbag: Imu topic"),
        gps_topic: str | None = typer.Option(None, "--gps-topic", help="rosbag: NavSatFix topic"),
        start_pose: str | None = typer.Option(None, "--start-pose", metavar="X,Y,YAW",
                                              help="the recording's known start pose in the map frame (metres, "
                                                   "metres, degrees): scores align SLAM paths by it"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing dataset of that name"),
        store_root: str | None = typer.Option(None, "--store", help="store folder or URL (default: settings)"),
        json_out: bool = typer.Option(False, "--json", help="print the imported dataset as JSON"),
        progress: bool = typer.Option(True, "--progress/--no-progress"),
    ) -> None:
        """Import a recording or a map into the dataset store (all or nothing)."""
        from ..importers import IMPORT_FORMATS, import_dataset
        from ..pipelines.reference import parse_xy_yaw
        from ..store import Store

        with user_errors():
            if fmt.lower() not in IMPORT_FORMATS:
                raise ValueError(f"unknown import format {fmt!r}; known: {', '.join(IMPORT_FORMATS)}")
            store = Store(store_root)
            if store.exists(name) and not overwrite:
                raise ValueError(f"dataset {name!r} already exists in {store.url} (use --overwrite)")
            options = {"max_range": max_range} if max_range is not None else {}
            if max_range is not None and fmt.lower() != "carmen":
                raise ValueError("--max-range applies to carmen imports only")
            topics = {"scan_topic": scan_topic, "odom_topic": odom_topic, "imu_topic": imu_topic,
                      "gps_topic": gps_topic}
            topics = {k: v for k, v in topics.items() if v is not None}
            if topics and fmt.lower() != "rosbag":
                raise ValueError("--scan-topic/--odom-topic/--imu-topic/--gps-topic apply to rosbag imports only")
            options.update(topics)
            with _progress(f"importing {path.name}", progress) as update:
                ds = import_dataset(fmt, path, name, crs=crs, offset=offset, map_path=map_file,
                                    map_format=map_format, progress=update, **options)
                ds.manifest.provenance.setdefault("command", _command_line())
                if start_pose is not None:
                    ds.manifest.extra.update(start_pose=list(parse_xy_yaw(start_pose, "--start-pose")),
                                             start_pose_source="given at import")
                update(0, None)
                store.write_dataset(ds, overwrite=overwrite)
            info = store.describe(name)
        late = ds.manifest.provenance.get("out_of_order_records")
        if late:
            err_console.print(f"[yellow]warning:[/] {path}: {late['count']} laser records are stamped earlier than "
                              f"the record before them (first at line {late['first_line']}); the scans are stored "
                              "in stamp order, and SLAM runs them in recording order from each record's own "
                              "odometry pose (scan_odometry)", highlight=False)
        if json_out:
            print_json(info)
        else:
            err_console.print(f"imported [bold]{name}[/]: {info['n_scans']} scans, {info['n_points']} points, "
                              f"parts {', '.join(info['sensors']) or '-'} -> {info['path']}", highlight=False)

    @app.command("start-pose")
    def start_pose_cmd(
        dataset: str = typer.Argument(..., help="dataset name in the store"),
        pose: str | None = typer.Argument(None, metavar="X,Y,YAW", help="the known start pose (metres, metres, "
                                          "degrees); without it, print the current one"),
        store_root: str | None = typer.Option(None, "--store", help="store folder or URL (default: settings)"),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """Show or set a dataset's known start pose, by which the paper's scores align SLAM paths."""
        from ..pipelines.reference import parse_xy_yaw
        from ..store import Store

        with user_errors():
            store = Store(store_root)
            if pose:
                store.set_start_pose(dataset, parse_xy_yaw(pose, "X,Y,YAW"), "given by a user")
            sp = store.read_dataset(dataset, parts=["truth"]).start_pose()
        out = {"dataset": dataset, "start_pose": None if sp is None else list(sp.pose),
               "source": None if sp is None else sp.source}
        if json_out:
            print_json(out)
        elif sp is None:
            typer.echo(f"{dataset}: no known start pose (scores align by an SE(2) fit on the first valid poses)")
        else:
            typer.echo(f"{dataset}: start pose {', '.join(f'{v:.6g}' for v in sp.pose)} ({sp.source})")

    @app.command("datasets")
    def datasets(
        store_root: str | None = typer.Option(None, "--store", help="store folder or URL (default: settings)"),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """List the datasets in the store."""
        from ..errors import DatasetError
        from ..store import Store

        with user_errors():
            store = Store(store_root)
            rows, broken = [], []
            for name, m in store.list_entries():
                try:
                    if isinstance(m, Exception):
                        raise m
                    rows.append(_summary(store.describe(name)))
                except DatasetError as e:
                    broken.append({"name": name, "error": str(e)})
        if json_out:
            print_json({"store": store.url, "datasets": rows, "broken": broken})
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"datasets in {store.url}")
        for col in ("name", "scans", "points", "parts", "simulated", "runs", "source"):
            table.add_column(col)
        for r in rows:
            table.add_row(r["name"], str(r["n_scans"]), str(r["n_points"]), ", ".join(r["sensors"]),
                          "yes" if r["simulated"] else "", str(r["n_artifacts"] or ""),
                          Path(str(r["source"])).name if r["source"] else "")
        Console().print(table)
        for b in broken:
            err_console.print(f"[yellow]broken:[/] {b['name']}: {b['error']}", highlight=False)

    @app.command("export")
    def export(
        dataset: str = typer.Argument(..., help="dataset name in the store, or a dataset folder"),
        out: Path = typer.Argument(..., help="output file or folder"),
        what: str = typer.Option(..., "--what", help="trajectory | map | scans"),
        fmt: str | None = typer.Option(None, "--format",
                                          help="trajectory: tum|kitti|csv|frames|pose; map: geojson|segments|csv; "
                                               "scans: uos|xyz|ply|pcd|las (default: from OUT's extension)"),
        trajectory: str | None = typer.Option(None, "--trajectory",
                                                 help="truth | odometry | odometry_gyro (default: trajectory: the "
                                                      "first present; scans: what the robot had, odometry_gyro, "
                                                      "else odometry; the truth only when named)"),
        at_scans: bool = typer.Option(False, "--at-scans", help="trajectory: resample at the scan times"),
        scans: str | None = typer.Option(None, "--scans", help="scans: 1-based inclusive, e.g. 1-10,20"),
        merge: bool = typer.Option(False, "--merge", help="scans: one file, all scans moved by --trajectory"),
        overwrite: bool = typer.Option(False, "--overwrite"),
        json_out: bool = typer.Option(False, "--json"),
        progress: bool = typer.Option(True, "--progress/--no-progress"),
    ) -> None:
        """Export a dataset's trajectory, map or scans to files."""
        from ..store import resolve_dataset

        with user_errors():
            if what not in ("trajectory", "map", "scans"):
                raise ValueError(f"--what must be trajectory, map or scans, not {what!r}")
            if out.exists() and not overwrite:
                raise ValueError(f"{out}: already exists (use --overwrite)")
            store, name = resolve_dataset(dataset)
            if what == "trajectory":
                result = _export_trajectory(store, name, out, fmt, trajectory, at_scans)
            elif what == "map":
                result = _export_map(store, name, out, fmt)
            else:
                with _progress(f"exporting {name}", progress) as update:
                    result = _export_scans(store, name, out, fmt, trajectory, scans, merge, overwrite, update)
        if json_out:
            print_json({"dataset": name, "what": what, **result})
        else:
            err_console.print(f"exported {what} of [bold]{name}[/] -> {result['path']}{_which_line(what, result)}",
                              highlight=False, soft_wrap=True)


def _which_line(what: str, result: dict) -> str:
    """Which trajectory the files carry, said on the export's one line."""
    if what == "map":
        return ""
    which = result.get("trajectory")
    if what == "trajectory":
        return f" (trajectory: {which})"
    poses = "poses" if result.get("merge") else ".pose files"
    if which is None:
        return "" if result["format"] != "uos" else f" ({poses}: zero, the dataset has no odometry)"
    note = ", the answer, not what the robot had" if which == "truth" else ""
    return f" ({poses}: {which}{note})"


def _command_line() -> str:
    import shlex
    import sys

    return " ".join(shlex.quote(a) for a in ["refpath", *sys.argv[1:]])


def _export_trajectory(store, name, out: Path, fmt, which, at_scans) -> dict:
    from ..formats.trajectories import write_trajectory

    ds = store.read_dataset(name, parts=list(TRAJECTORIES))
    which, traj = _pick_trajectory(ds, which)
    fmt = fmt.lower() if fmt else None
    if at_scans or fmt in ("frames", "pose"):  # 3DTK folders hold one file per scan
        traj = _poses_at_scans(ds, traj)
    path = write_trajectory(traj, out, fmt=fmt)
    return {"path": str(path), "trajectory": which, "n_poses": len(traj), "format": fmt}


def _export_map(store, name, out: Path, fmt) -> dict:
    from ..formats.maps import write_map

    ds = store.read_dataset(name, parts=["map"])
    if ds.map is None:
        raise ValueError(f"dataset {name!r} has no reference map")
    crs, offset = ds.manifest.crs, ds.manifest.offset
    geojson = (fmt or "").lower() == "geojson" or (fmt is None and out.suffix.lower() in (".geojson", ".json"))
    if geojson and crs in ("", "local"):
        raise ValueError(f"dataset {name!r} has no geo-referenced CRS ({crs!r}): GeoJSON needs one; "
                         "use --format segments or csv")
    path = write_map(ds.map, out, fmt=fmt.lower() if fmt else None, crs=crs, offset=offset)
    return {"path": str(path), "n_segments": len(ds.map.segments), "n_buildings": ds.map.n_buildings,
            "format": fmt}


_SCAN_EXT = {"uos": ".3d", "xyz": ".xyz", "ply": ".ply", "pcd": ".pcd", "las": ".las"}


def _export_scans(store, name, out: Path, fmt, which, scans_arg, merge, overwrite, update) -> dict:
    from ..algorithms import geometry
    from ..formats.pointclouds import write_pointcloud
    from ..store import atomic_output_dir

    ds = store.read_dataset(name, parts=["scans", *TRAJECTORIES])
    if ds.scans is None:
        raise ValueError(f"dataset {name!r} has no scans")
    n = ds.manifest.n_scans
    sel = _parse_scan_ranges(scans_arg, n) if scans_arg else np.arange(n)
    suffix = out.suffix.lower().lstrip(".")
    if not merge and suffix in ("xyz", "ply", "pcd", "las"):
        raise ValueError(f"{out}: looks like one file; add --merge to write all scans into it, "
                         "or give a folder for one file per scan")
    fmt = (fmt or (suffix if merge else "uos")).lower()
    if fmt == "3d":
        fmt = "uos"
    if fmt not in _SCAN_EXT:
        raise ValueError(f"--format for scans must be one of {', '.join(_SCAN_EXT)}, not {fmt!r}")
    if not merge and fmt != "uos":  # xyz/ply/pcd/las per scan carry no pose
        if which is not None:
            raise ValueError(f"--trajectory {which}: {fmt} files per scan carry no pose; use --format uos, "
                             "or --merge to move the scans by it")
        traj = None
    else:
        which, traj = _pick_trajectory(ds, which, required=merge, default=ROBOT_TRAJECTORIES)
    poses = _poses_at_scans(ds, traj).poses if traj is not None else None
    if merge:
        if fmt == "uos":
            raise ValueError("--merge writes one xyz, ply, pcd or las file, not uos")
        T = geometry.pose_to_matrix(poses[sel])
        pts = [geometry.transform_points(T[k], np.asarray(ds.scans[i], np.float64)) for k, i in enumerate(sel)]
        inten = None
        if ds.scans.intensity is not None:
            inten = np.concatenate([ds.scans.intensity_of(i) for i in sel])
        update(len(sel), len(sel))
        allpts = np.concatenate(pts) if pts else np.zeros((0, 3))
        path = write_pointcloud(out, allpts, fmt=fmt, intensity=inten)
        return {"path": str(path), "n_scans": len(sel), "n_points": len(allpts), "format": fmt,
                "trajectory": which, "merge": True}
    total = 0
    with atomic_output_dir(out, overwrite=overwrite) as tmp:
        for k, i in enumerate(sel):
            pts = np.asarray(ds.scans[i])
            kw = {"intensity": ds.scans.intensity_of(i)}
            if fmt == "uos":
                kw["pose"] = poses[i] if poses is not None else None
            # 3DTK pairs scanNNN.3d with scanNNN.pose/.frames by number: NNN is the 0-based index
            write_pointcloud(Path(tmp) / f"scan{int(i):03d}{_SCAN_EXT[fmt]}", pts, fmt=fmt, **kw)
            total += len(pts)
            update(k + 1, len(sel))
    return {"path": str(out), "n_scans": len(sel), "n_points": int(total), "format": fmt, "trajectory": which}
