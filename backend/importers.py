"""Turn the files users have (CARMEN logs, ROS bags, uos/rts scan folders, map files)
into a Dataset ready for the store. Reading is done by backend/formats; this module
only assembles the parts, so that the CLI and the web API import the same way.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from .algorithms.trajectory import Trajectory
from .dataset import Dataset, Manifest, ReferenceMap, Scans
from .errors import FormatError
from .formats.scan_names import RTS_ODOMETRY_NAME, RTS_SCAN, UOS_SCAN
from .store import validate_name

IMPORT_FORMATS = ("carmen", "rosbag", "uos", "rts", "map")
Progress = Callable[[int, int | None], None]  # (done, total or None)


def import_dataset(fmt: str, path, name: str, crs: str | None = None, offset=None, map_path=None,
                   map_format: str | None = None, progress: Progress | None = None, **options) -> Dataset:
    """A validated Dataset named `name` from `path` in format `fmt` (one of IMPORT_FORMATS).

    crs/offset: the map frame (for `map`, and for `--map`; else only recorded).
    map_path: a reference map file attached to the dataset, converted into its frame.
    options: per format (carmen: max_range; rosbag: topic choices, see import_rosbag).
    """
    validate_name(name)  # fail before any slow reading
    fmt = fmt.lower()
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    progress = progress or (lambda done, total: None)
    if fmt == "carmen":
        ds = import_carmen(path, name, progress=progress, **options)
    elif fmt == "rosbag":
        ds = import_rosbag(path, name, crs=crs, offset=offset, progress=progress, **options)
    elif fmt == "uos":
        ds = import_uos(path, name, progress=progress, **options)
    elif fmt == "rts":
        ds = import_rts(path, name, progress=progress, **options)
    elif fmt == "map":
        if map_path is not None:
            raise ValueError("import map: the map is PATH itself; --map is for attaching a map to scans")
        ds = import_map(path, name, crs=crs, offset=offset, map_format=map_format, **options)
    else:
        raise ValueError(f"unknown import format {fmt!r}; known: {', '.join(IMPORT_FORMATS)}")
    if fmt not in ("map", "rosbag"):  # those two put crs/offset into their frame themselves
        if map_path is not None:
            attach_map(ds, map_path, crs=crs, offset=offset, map_format=map_format)
        else:
            if crs is not None:
                ds.manifest.crs = crs
            if offset is not None:
                ds.manifest.offset = (float(offset[0]), float(offset[1]))
    if fmt == "rosbag" and map_path is not None:
        attach_map(ds, map_path, crs=crs, offset=offset, map_format=map_format)
    ds.manifest.provenance = {"source": str(path.resolve()), "format": fmt,
                              "imported": datetime.now(UTC).isoformat(timespec="seconds"),
                              **ds.manifest.provenance}
    ds.manifest.sensors = ds.present_parts()
    ds.validate()
    return ds


# -- CARMEN -------------------------------------------------------------------------------


def import_carmen(path, name: str, max_range: float | None = None, progress: Progress | None = None) -> Dataset:
    """Each FLASER/RLASER/ROBOTLASER1 record a 2D scan (z = 0, robot frame, the record's own
    timestamp, so results can be scored against the log's relations); ODOM as odometry."""
    from .formats.carmen import carmen_to_dataset, read_carmen

    if progress:
        progress(0, None)
    log = read_carmen(path)
    how = "given"
    if max_range is None:
        max_range, how = no_echo_range(log.ranges)
    ds = carmen_to_dataset(log, name, max_range=max_range)
    ds.manifest.provenance.update(n_laser_records=int(log.n_laser), n_odom_records=int(log.n_odometry),
                                  max_range=max_range, max_range_from=how)
    if progress:
        progress(1, 1)
    return ds


def no_echo_range(ranges, min_share: float = 1e-3) -> tuple[float | None, str]:
    """The scanner's "no echo" reading of a log, if it has one: its largest value when that
    value repeats in at least `min_share` of all readings (aces: 50.00 m in 0.8 %, intel:
    81.83 m in 2.8 %). Readings at it are not walls. (None, 'default') if none stands out."""
    if not len(ranges):
        return None, "default"
    r = np.concatenate([np.asarray(x, np.float32).ravel() for x in ranges])
    r = r[np.isfinite(r)]
    if not len(r):
        return None, "default"
    top = float(r.max())
    if top > 0 and np.count_nonzero(r >= top) >= min_share * len(r):
        return float(np.float32(top)), "no-echo reading of the log"
    return None, "default"


# -- ROS bags ------------------------------------------------------------------------------


def import_rosbag(path, name: str, crs: str | None = None, offset=None, progress: Progress | None = None,
                  scan_topic: str | None = None, odom_topic: str | None = None, imu_topic: str | None = None,
                  gps_topic: str | None = None) -> Dataset:
    """A ROS 1/2 bag: one scan per PointCloud2 (else LaserScan) message, Odometry, Imu and
    NavSatFix topics (the first of each kind unless named). GPS fixes are projected into
    crs/offset (default: from the fixes' position)."""
    from .formats.rosbag import bag_to_dataset, describe_bag, read_bag

    wanted = [t for t in (scan_topic, odom_topic, imu_topic, gps_topic) if t is not None]
    counts = describe_bag(path)["counts"]
    total = sum(counts[t] for t in wanted) if wanted else sum(counts.values())
    done = [0]

    def advance(n: int) -> None:
        done[0] += n
        if progress:
            progress(min(done[0], total), total)

    # Named topics restrict decoding; otherwise every supported topic (and /tf_static) is read.
    topics = None
    if wanted:
        topics = wanted + [t for t in counts if t.endswith("tf_static")]
    contents = read_bag(path, topics=topics, progress=advance)
    return bag_to_dataset(contents, name, scan_topic=scan_topic, odom_topic=odom_topic, imu_topic=imu_topic,
                          gps_topic=gps_topic, crs=crs, offset=offset)


# -- uos and rts scan folders ------------------------------------------------------------


def _numbered(folder: Path, pattern: re.Pattern, group: int, what: str) -> list[tuple[int, Path]]:
    if not folder.is_dir():
        raise FormatError(folder, f"expected a folder of {what} files")
    found = []
    for p in folder.iterdir():
        m = pattern.match(p.name)
        if m:
            found.append((int(m.group(group)), p))
    if not found:
        raise FormatError(folder, f"no {what} files in this folder")
    found.sort()
    numbers = [n for n, _ in found]
    if len(set(numbers)) != len(numbers):
        dup = next(n for n in numbers if numbers.count(n) > 1)
        raise FormatError(folder, f"scan number {dup} appears twice")
    return found


def _scans_from_clouds(clouds) -> Scans:
    pts = []
    for c in clouds:
        p = c.points if c.offset is None else c.absolute_points().astype(np.float32)
        pts.append(p)
    inten = [c.intensity for c in clouds] if clouds and all(c.intensity is not None for c in clouds) else None
    return Scans.from_list(pts, intensity=inten)


def import_uos(folder, name: str, progress: Progress | None = None) -> Dataset:
    """A folder of 3DTK `scanNNN.3d` (+ `scanNNN.pose`): scans in file-number order; the
    poses become the odometry stream (an initial trajectory). uos files carry no times,
    so each scan's timestamp is its position in the folder (0, 1, 2, ... seconds)."""
    from .formats.pointclouds import read_uos

    folder = Path(folder)
    files = _numbered(folder, UOS_SCAN, 1, "uos scanNNN.3d")
    clouds = []
    for k, (_, p) in enumerate(files):
        clouds.append(read_uos(p))
        if progress:
            progress(k + 1, len(files))
    have_pose = [c.pose is not None for c in clouds]
    if any(have_pose) and not all(have_pose):
        missing = files[have_pose.index(False)][1].with_suffix(".pose")
        raise FormatError(missing, "missing: some scans have a .pose file and this one has none")
    n = len(clouds)
    t = np.arange(n, dtype=np.float64)
    odo = None
    if all(have_pose):
        odo = Trajectory(t, np.stack([c.pose for c in clouds]), indices=np.arange(n), name="uos .pose",
                         meta={"source": "uos .pose files"})
    man = Manifest(name=name, n_scans=n, crs="local", offset=(0.0, 0.0), scan_kind="3d",
                   provenance={"scan_numbers": [files[0][0], files[-1][0]], "timestamps": "scan order"})
    return Dataset(man, t, scans=_scans_from_clouds(clouds), odometry=odo)


def import_rts(folder, name: str, progress: Progress | None = None, time_scale: float = 1.0) -> Dataset:
    """The paper's recording format: `scan3d_0_N.3d` scans and `odometry_0_sync_interpol.dat`
    (line N belongs to scan N) giving each scan's odometry pose and timestamp."""
    from .formats.pointclouds import read_rts_scan
    from .formats.trajectories import read_rts_odometry

    folder = Path(folder)
    files = _numbered(folder, RTS_SCAN, 2, "rts scan3d_0_N.3d")
    odo_path = folder / RTS_ODOMETRY_NAME
    if not odo_path.is_file():
        raise FormatError(odo_path, "missing: an rts folder needs its odometry file")
    odo_all = read_rts_odometry(odo_path, time_scale=time_scale)
    numbers = np.array([n for n, _ in files])
    if numbers.max() >= len(odo_all):
        bad = int(numbers[numbers >= len(odo_all)][0])
        raise FormatError(odo_path, f"{len(odo_all)} odometry lines, but scan3d_0_{bad}.3d needs line {bad + 1}")
    odo = odo_all.subset(numbers)
    if np.any(np.diff(odo.timestamps) < 0):
        raise FormatError(odo_path, "timestamps of the scans are not in time order")
    clouds = []
    for k, (_, p) in enumerate(files):
        clouds.append(read_rts_scan(p))
        if progress:
            progress(k + 1, len(files))
    n = len(files)
    odo = Trajectory(odo.timestamps, odo.poses, indices=np.arange(n), name="rts odometry",
                     meta={"source": RTS_ODOMETRY_NAME, "time_scale": time_scale})
    man = Manifest(name=name, n_scans=n, scan_kind="3d",
                   provenance={"scan_numbers": [int(numbers[0]), int(numbers[-1])]})
    return Dataset(man, odo.timestamps.copy(), scans=_scans_from_clouds(clouds), odometry=odo)


# -- maps ------------------------------------------------------------------------------------


def import_map(path, name: str, crs: str | None = None, offset=None, map_format: str | None = None) -> Dataset:
    """A reference map file alone: a dataset with 0 scans and a map, in the map's frame."""
    from .formats.maps import read_map

    mf = read_map(path, fmt=map_format, crs=crs, offset=offset)
    man = Manifest(name=name, n_scans=0, crs=mf.crs, offset=tuple(map(float, mf.offset)),
                   provenance={"map_format": mf.source_format, "n_buildings": mf.map.n_buildings})
    return Dataset(man, np.zeros(0), map=_clean_map(mf.map))


def attach_map(ds: Dataset, map_path, crs: str | None = None, offset=None, map_format: str | None = None) -> None:
    """Read a reference map into `ds` (in place): the dataset takes the map's CRS and offset."""
    from .formats.maps import read_map

    if crs is None and ds.manifest.crs not in ("", "local"):
        crs = ds.manifest.crs
        offset = offset if offset is not None else ds.manifest.offset
    mf = read_map(map_path, fmt=map_format, crs=crs, offset=offset)
    ds.map = _clean_map(mf.map)
    ds.manifest.crs = mf.crs
    ds.manifest.offset = tuple(map(float, mf.offset))
    ds.manifest.provenance["map"] = {"source": str(Path(map_path).resolve()), "format": mf.source_format,
                                     "n_buildings": mf.map.n_buildings}


def _clean_map(m: ReferenceMap) -> ReferenceMap:
    return ReferenceMap(np.asarray(m.segments, np.float64).reshape(-1, 4), np.asarray(m.building_ids, np.int32),
                        None if m.building_heights is None else np.asarray(m.building_heights, np.float64))
