"""What a file or folder holds, for `refpath info`: format, counts, extent, CRS.

Inspection above the readers: it sniffs with `formats/` and asks the store about dataset
folders and names, so it lives outside `formats/`, which never imports the store.

`describe(path)` recognises every format refpath reads. Its dict always has `format` and
`path`; where they apply: n_points, n_poses, n_segments, n_buildings, n_scans, n_laser,
n_odometry, points_per_scan, extent ({"min": [...], "max": [...]}), crs, offset.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .errors import FormatError
from .formats.scan_names import RTS_ODOMETRY_NAME, RTS_SCAN, UOS_SCAN

_CARMEN_KINDS = ("ODOM", "FLASER", "RLASER", "ROBOTLASER1", "PARAM", "SYNC", "TRUEPOS", "RAWLASER1", "NMEA")
# Folders of scans up to this many bytes are parsed in full; bigger ones are counted by lines.
_FULL_PARSE_BYTES = 100 * 2**20


def describe(path) -> dict:
    """Describe a supported file, folder, dataset folder or store dataset name."""
    s = os.fspath(path)
    p = Path(s)
    if "://" in s or (p.is_dir() and _is_dataset_dir(p)):
        return _describe_dataset(s)
    if not p.exists():
        if "/" not in s and os.sep not in s:
            d = _describe_store_name(s)
            if d is not None:
                return d
        raise FileNotFoundError(f"{p}: no such file or folder")
    out = _describe_dir(p) if p.is_dir() else _describe_file(p)
    out.setdefault("path", str(p))
    if p.is_file():
        out.setdefault("bytes", p.stat().st_size)
    return out


# ---------------------------------------------------------------- datasets

def _is_dataset_dir(p) -> bool:
    try:
        from .store import is_dataset_dir
    except ImportError:
        return (Path(p) / "manifest.json").is_file()
    return is_dataset_dir(p)


def _describe_dataset(s: str) -> dict:
    from .store import resolve_dataset

    store, name = resolve_dataset(s)
    return _dataset_summary(store.describe(name), store, name)


def _describe_store_name(name: str) -> dict | None:
    try:
        from .store import open_store

        store = open_store()
        if not store.exists(name):
            return None
    except Exception:  # noqa: BLE001 - an unusable store just means: not a store name
        return None
    return _dataset_summary(store.describe(name), store, name)


def _dataset_summary(d: dict, store, name) -> dict:
    out = {"format": "refpath-dataset", **d}
    out.setdefault("n_scans", d.get("n_scans"))
    arrays = d.get("arrays", {})
    # Beams per scan as the sensor records them (simulated datasets put it in the manifest),
    # else the mean number of stored points.
    pps = (d.get("extra") or {}).get("points_per_scan")
    if pps is None and d.get("n_scans") and d.get("n_points"):
        pps = round(d["n_points"] / d["n_scans"])
    if pps is not None:
        out.setdefault("points_per_scan", int(pps))

    def rows(key):
        a = arrays.get(key)
        return int(a["shape"][0]) if a and a.get("shape") else None

    for key, arr in (("n_odometry", "odometry/poses"), ("n_truth", "truth/poses"), ("n_gps", "gps/timestamps"),
                     ("n_imu", "imu/timestamps")):
        n = rows(arr)
        if n is not None:
            out[key] = n
    if rows("map/segments") is not None:
        try:
            ds = store.read_dataset(name, parts=["map"])
            out["n_buildings"] = int(ds.map.n_buildings) if ds.map is not None else 0
            from .formats.maps import map_extent

            out["extent"] = map_extent(ds.map) if ds.map is not None else None
        except Exception:  # noqa: BLE001, S110 - the summary still stands without the map details
            pass
    return out


# ---------------------------------------------------------------- folders

def _describe_dir(p: Path) -> dict:
    from .formats import rosbag

    if rosbag.is_bag(p):
        return _describe_bag(p)
    names = [e.name for e in p.iterdir() if e.is_file()]
    rts = sorted((int(m.group(2)), n) for n in names if (m := RTS_SCAN.match(n)))
    uos = sorted((int(m.group(1)), n) for n in names if (m := UOS_SCAN.match(n)))
    if rts:
        return _describe_scan_folder(p, [n for _, n in rts], "rts-folder", "rts")
    if uos:
        return _describe_scan_folder(p, [n for _, n in uos], "uos-folder", "uos")
    traj = _try_trajectory(p)
    if traj is not None:
        return traj
    files = {e.name: f for e in sorted(p.iterdir())[:500] if e.is_file() and (f := _quick_format(e))}
    if files:
        return {"format": "folder", "path": str(p), "n_files": len(files), "files": files}
    raise FormatError(p, "no supported data in this folder (uos scanNNN.3d, rts scan3d_0_N.3d, "
                         "scanNNN.frames/.pose, a ROS 2 bag or a refpath dataset)")


def _describe_scan_folder(p: Path, files: list[str], fmt: str, cloud_fmt: str) -> dict:
    total = sum((p / f).stat().st_size for f in files)
    per_scan, lo, hi = [], None, None
    exact = total <= _FULL_PARSE_BYTES and _have_pointclouds()
    for f in files:
        if exact:
            d = _pointcloud_description(p / f, cloud_fmt)
            per_scan.append(int(d["n_points"]))
            if d.get("extent") and d["n_points"]:
                mn, mx = np.array(d["extent"]["min"]), np.array(d["extent"]["max"])
                lo = mn if lo is None else np.minimum(lo, mn)
                hi = mx if hi is None else np.maximum(hi, mx)
        else:
            per_scan.append(_count_point_lines(p / f))
    out = {"format": fmt, "path": str(p), "n_scans": len(files), "n_points": int(sum(per_scan)),
           "points_per_scan": per_scan, "scan_files": [files[0], files[-1]] if files else []}
    if not exact:
        out["counts"] = "line counts (folder too big to parse for info)"
    if lo is not None:
        out["extent"] = {"min": lo.round(4).tolist(), "max": hi.round(4).tolist()}
    if fmt == "rts" or fmt == "rts-folder":
        odo = p / RTS_ODOMETRY_NAME
        if odo.is_file():
            try:
                from .formats.trajectories import describe_trajectory

                out["n_odometry"] = int(describe_trajectory(odo, "rts")["n_poses"])
            except ImportError:
                out["n_odometry"] = _count_point_lines(odo)
    traj = _try_trajectory(p)
    if traj is not None:
        out["n_poses"] = traj["n_poses"]
        out["poses_format"] = traj["format"]
    return out


def _count_point_lines(f: Path) -> int:
    with open(f, "rb") as fh:
        first = fh.readline()
        n = sum(1 for line in fh if line.strip()) + (1 if first.strip() else 0)
    # uos header line such as "360 x 225"
    if b"x" in first.lower() and not re.match(rb"^\s*[-+0-9.eE]+(\s+[-+0-9.eE]+)+\s*$", first):
        n -= 1
    return n


def _try_trajectory(p: Path) -> dict | None:
    try:
        from .formats.trajectories import describe_trajectory, detect_trajectory_format
    except ImportError:
        return None
    fmt = detect_trajectory_format(p)
    if fmt is None:
        return None
    return describe_trajectory(p, fmt)


def _have_pointclouds() -> bool:
    try:
        from .formats.pointclouds import describe_pointcloud  # noqa: F401
    except ImportError:
        return False
    return True


def _pointcloud_description(f: Path, fmt: str | None = None) -> dict:
    from .formats.pointclouds import describe_pointcloud

    return describe_pointcloud(f, fmt)


# ---------------------------------------------------------------- files

def _describe_file(p: Path) -> dict:
    from .formats import maps, rosbag

    name = p.name.lower()
    if rosbag.is_bag(p):
        return _describe_bag(p)
    if name.endswith(".relations"):
        return _describe_relations(p)
    if re.search(r"\.clf(\.gz|\.bz2|\.xz)?$", name) or _sniff_carmen(p):
        return _describe_carmen(p)
    if name.endswith((".nmea", ".gps")) or _sniff_nmea(p):
        return _describe_nmea(p)
    if name.endswith(".csv") and _sniff_gps_csv(p):
        return _describe_gps_csv(p)
    if not name.endswith((".xyz", ".pts")):
        fmt = maps.detect_map_format(p)
        if fmt is not None:
            return _describe_map(p, fmt)
    traj = _try_trajectory(p) if not _is_pointcloud_name(p) else None
    if traj is not None:
        return traj
    if _have_pointclouds():
        from .formats.pointclouds import detect_pointcloud_format

        if detect_pointcloud_format(p) is not None:
            return _pointcloud_description(p)
    if name.endswith(".txt") and _sniff_relations(p):
        return _describe_relations(p)
    raise FormatError(p, "not a file format refpath knows (point clouds, trajectories, maps, CARMEN logs, "
                         "relations, NMEA/GPS CSV, ROS bags)")


def _quick_format(p: Path) -> str | None:
    """The format of a file from its name and first lines only (for folder listings)."""
    from .formats import maps, rosbag

    name = p.name.lower()
    if rosbag.is_bag(p):
        return "rosbag"
    if name.endswith(".relations"):
        return "relations"
    if re.search(r"\.clf(\.gz|\.bz2|\.xz)?$", name) or _sniff_carmen(p):
        return "carmen"
    if name.endswith((".nmea", ".gps")) or _sniff_nmea(p):
        return "nmea"
    if name.endswith(".csv") and _sniff_gps_csv(p):
        return "gps-csv"
    try:
        fmt = maps.detect_map_format(p)
        if fmt is None and not _is_pointcloud_name(p):
            from .formats.trajectories import detect_trajectory_format

            fmt = detect_trajectory_format(p)
        if fmt is None:
            from .formats.pointclouds import detect_pointcloud_format

            fmt = detect_pointcloud_format(p)
    except (ImportError, OSError, UnicodeDecodeError, ValueError):
        return None
    return fmt


def _is_pointcloud_name(p: Path) -> bool:
    return p.suffix.lower() in (".3d", ".xyz", ".pts", ".ply", ".pcd", ".las", ".laz")


def _head_lines(p: Path, k: int = 20) -> list[str]:
    from .formats.carmen import open_text

    out = []
    try:
        with open_text(p) as f:
            for line in f:
                out.append(line.rstrip("\n"))
                if len(out) >= k:
                    break
    except (OSError, EOFError, UnicodeDecodeError, ValueError):
        return []
    return out


def _sniff_carmen(p: Path) -> bool:
    for line in _head_lines(p, 50):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        return tok[0] in _CARMEN_KINDS
    return False


def _sniff_nmea(p: Path) -> bool:
    for line in _head_lines(p, 20):
        s = line.strip()
        if not s:
            continue
        k = s.find("$")
        return k >= 0 and re.match(r"^\$[A-Z]{2}(GGA|RMC|GSA|GSV|VTG|GLL|ZDA),", s[k:]) is not None
    return False


def _sniff_gps_csv(p: Path) -> bool:
    lines = [ln for ln in _head_lines(p, 5) if ln.strip() and not ln.startswith("#")]
    if not lines:
        return False
    names = {c.strip().lower() for c in lines[0].split(",")}
    return bool(names & {"lat", "latitude"}) and bool(names & {"lon", "lng", "longitude", "long"})


def _sniff_relations(p: Path) -> bool:
    for line in _head_lines(p, 20):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        try:
            v = [float(t) for t in tok]
        except ValueError:
            return False
        # TUM has a unit quaternion at the end; relations end in roll pitch yaw.
        return len(v) == 8 and abs(np.linalg.norm(v[4:8]) - 1.0) > 1e-3
    return False


def _describe_bag(p: Path) -> dict:
    from .formats import rosbag

    info = rosbag.describe_bag(p)
    types, counts = info["msgtypes"], info["counts"]

    def total(t):
        return int(sum(counts[k] for k, v in types.items() if v == t))

    n_laser, n_cloud = total(rosbag.LASERSCAN), total(rosbag.POINTCLOUD2)
    out = {"format": f"rosbag{info['ros_version']}", "ros_version": info["ros_version"],
           "topics": {k: {"type": types[k], "count": int(counts[k])} for k in sorted(counts)},
           "n_messages": int(sum(counts.values())),
           "n_laser": n_laser, "n_pointcloud": n_cloud, "n_scans": n_cloud if n_cloud else n_laser,
           "n_odometry": total(rosbag.ODOMETRY), "n_imu": total(rosbag.IMU), "n_gps": total(rosbag.NAVSATFIX),
           "start_time": info["start_time"], "end_time": info["end_time"]}
    if info["start_time"] is not None:
        out["duration"] = info["end_time"] - info["start_time"]
    return out


def _describe_carmen(p: Path) -> dict:
    from .formats.carmen import read_carmen

    log = read_carmen(p)
    kinds = {k: log.laser_kinds.count(k) for k in sorted(set(log.laser_kinds))}
    beams = sorted({len(r) for r in log.ranges})
    out = {"format": "carmen", "n_laser": log.n_laser, "n_odometry": log.n_odometry, "n_scans": log.n_laser,
           "laser_records": kinds, "beams_per_scan": beams,
           "points_per_scan": beams[0] if len(beams) == 1 else beams, "params": log.params}
    t = np.concatenate([log.laser_timestamps, log.odom_timestamps])
    if len(t):
        out.update(start_time=float(t.min()), end_time=float(t.max()), duration=float(t.max() - t.min()))
    if log.n_odometry:
        xy = log.odom_poses[:, :2]
        out["extent"] = {"min": xy.min(0).round(4).tolist(), "max": xy.max(0).round(4).tolist()}
        out["odometry_length"] = float(np.hypot(*np.diff(xy, axis=0).T).sum())
    return out


def _describe_relations(p: Path) -> dict:
    from .formats.carmen import read_relations

    r = read_relations(p)
    return {"format": "relations", "n_relations": len(r),
            "n_poses": len(np.unique(np.concatenate([r.t1, r.t2]))),
            "start_time": float(min(r.t1.min(), r.t2.min())), "end_time": float(max(r.t1.max(), r.t2.max()))}


def _gps_summary(fmt: str, f) -> dict:
    ok = np.isfinite(f.latlon).all(axis=1)
    out = {"format": fmt, "n_fixes": len(f), "n_valid": int(ok.sum()), "n_poses": len(f), "crs": "EPSG:4326",
           "absolute_time": bool(f.absolute_time)}
    if len(f):
        out.update(start_time=float(f.timestamps.min()), end_time=float(f.timestamps.max()))
    if ok.any():
        ll = f.latlon[ok]
        out["extent"] = {"min": ll.min(0).tolist(), "max": ll.max(0).tolist(), "order": "lat, lon"}
        out["quality"] = {str(int(q)): int((f.quality == q).sum()) for q in np.unique(f.quality)}
    return out


def _describe_nmea(p: Path) -> dict:
    from .formats.nmea import read_nmea

    return _gps_summary("nmea", read_nmea(p))


def _describe_gps_csv(p: Path) -> dict:
    from .formats.nmea import read_gps_csv

    return _gps_summary("gps-csv", read_gps_csv(p))


def _describe_map(p: Path, fmt: str) -> dict:
    from .formats.maps import map_extent, read_map

    mf = read_map(p, fmt)
    m = mf.map
    out = {"format": fmt, "n_segments": len(m.segments), "n_buildings": int(m.n_buildings),
           "crs": mf.crs, "offset": list(mf.offset), "extent": map_extent(m),
           "wall_length": float(np.hypot(m.segments[:, 2] - m.segments[:, 0], m.segments[:, 3] - m.segments[:, 1]).sum()),
           "has_heights": m.building_heights is not None}
    for k in ("source_crs", "coordinates"):
        if k in mf.meta:
            out[k] = mf.meta[k]
    if mf.meta.get("skipped"):
        out["skipped"] = mf.meta["skipped"]
    return out
