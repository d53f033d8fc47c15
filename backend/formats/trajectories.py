"""Trajectory files: TUM, KITTI, CSV, 3DTK `.pose` / `.frames` folders (and rts odometry).

All become a Trajectory in metres/radians with our Euler convention (geometry.py).
- TUM: `timestamp tx ty tz qx qy qz qw`, `#` comments.
- KITTI: 12 numbers per line (rows 1-3 of the 4x4 pose, row-major); timestamps are the
  line index (0, 1, ...) unless a times file (one number per line) is given; indices =
  line index.
- CSV: a header naming the columns; `x,y,z,roll,pitch,yaw` (metres, radians; or
  `roll_deg,pitch_deg,yaw_deg`), optional `index` (1-based scan number in the file,
  0-based inside) and `timestamp`. Without a timestamp column the times are the indices.
- 3DTK folders: `scanNNN.pose` (x y z cm / theta_x theta_y theta_z deg) or
  `scanNNN.frames` (per line 16 numbers of a column-major 4x4 in cm plus a type code;
  the last line is the final pose), uos frame. 3DTK numbers scans from 000, so scanNNN
  is the 0-based index NNN (scan number NNN+1). Timestamps are the indices.
Readers raise FormatError naming file and line; writers write a temp file and rename.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..algorithms import geometry, ranges
from ..algorithms.trajectory import Trajectory
from ..errors import FormatError
from . import uos_frame
from ._textio import (
    data_line_numbers,
    format_rows,
    iter_data_lines,
    parse_fields,
    read_numeric_table,
    write_text_atomic,
)
from .scan_names import RTS_ODOMETRY_NAME

FORMATS = ("tum", "kitti", "csv", "frames", "pose", "rts")
WRITE_FORMATS = ("tum", "kitti", "csv", "frames", "pose")
FRAME_TYPES = {0: "invalid", 1: "icp", 2: "icp-inactive", 3: "lum", 4: "elch"}
_SCAN_FILE = re.compile(r"^scan(\d+)\.(pose|frames)$", re.IGNORECASE)
_CSV_ALIASES = {"index": ("index", "scan", "scan_index", "scan_number", "idx"),
                "timestamp": ("timestamp", "time", "t", "stamp"),
                "x": ("x",), "y": ("y",), "z": ("z",),
                "roll": ("roll",), "pitch": ("pitch",), "yaw": ("yaw", "theta", "heading")}
ROT_TOL = 1e-3  # |R^T R - I| allowed in files (they are printed with ~6 digits)


# ---------------------------------------------------------------- detection

def _scan_files(folder: Path, kind: str) -> list[tuple[int, Path]]:
    out = []
    for p in folder.iterdir():
        m = _SCAN_FILE.match(p.name)
        if m and m.group(2).lower() == kind and p.is_file():
            out.append((int(m.group(1)), p))
    return sorted(out)


def detect_trajectory_format(path) -> str | None:
    """'tum' | 'kitti' | 'csv' | 'frames' | 'pose' | 'rts', or None."""
    p = Path(path)
    if p.is_dir():
        if _scan_files(p, "frames"):
            return "frames"
        if _scan_files(p, "pose"):
            return "pose"
        return None
    if p.name.lower() == RTS_ODOMETRY_NAME:
        return "rts"
    suffix = p.suffix.lower()
    if suffix in (".tum", ".kitti", ".csv", ".frames", ".pose"):
        return suffix[1:]
    if not p.is_file():
        return {".txt": "tum"}.get(suffix)
    # Sniff the first data line: 8 numbers = TUM, 12 = KITTI, a header with commas = CSV.
    for _, line in iter_data_lines(p):
        if "," in line:
            names = [c.strip().lower() for c in line.split(",")]
            return "csv" if {"x", "y"} <= set(names) else None
        n = len(line.split())
        return {8: "tum", 12: "kitti"}.get(n)
    return None


# ---------------------------------------------------------------- reading

def read_trajectory(path, fmt: str | None = None, **kw) -> Trajectory:
    """Read a trajectory file or 3DTK folder; `fmt` overrides detection.

    Extra keywords go to the format's reader (e.g. `times=` for KITTI, `history=True` for
    frames folders).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such trajectory file or folder")
    fmt = (fmt or detect_trajectory_format(path) or "").lower()
    readers = {"tum": read_tum, "kitti": read_kitti, "csv": read_csv_trajectory,
               "frames": read_frames_folder, "pose": read_pose_folder, "rts": read_rts_odometry}
    if fmt not in readers:
        raise FormatError(path, f"unknown trajectory format {fmt or '(not detected)'}; known: {', '.join(FORMATS)}")
    return readers[fmt](path, **kw)


def _check_rotations(path, R, line_numbers, what="rotation"):
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    bad = np.flatnonzero((err > ROT_TOL) | (np.linalg.det(R) <= 0))
    if len(bad):
        k = int(bad[0])
        raise FormatError(path, f"{what} is not a proper rotation (|R^T R - I| = {err[k]:.2g}, "
                                f"det = {np.linalg.det(R[k]):.3g})", line=int(line_numbers[k]))


MAX_POSITION_M = 1e9  # beyond any recording (Earth's radius is 6.4e6 m): a broken file


def _check_positions(path, positions, line_numbers=None, files=None):
    """No position beyond ±MAX_POSITION_M (finite, but absurd: metrics would overflow).
    Names the line (line_numbers[k]) or, for folders, the file (files[k])."""
    bad = np.flatnonzero((np.abs(np.asarray(positions, np.float64)) > MAX_POSITION_M).any(axis=1))
    if len(bad):
        k = int(bad[0])
        where = Path(files[k]) if files is not None else path
        line = int(line_numbers()[k]) if line_numbers is not None else None
        raise FormatError(where, f"position {np.array2string(np.asarray(positions[k]), precision=3)} beyond "
                                 f"±{MAX_POSITION_M:g} m", line=line)


def read_tum(path) -> Trajectory:
    path = Path(path)
    t = read_numeric_table(path, 8, what="pose")
    q = t[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(norm < 1e-9)
    if len(bad):
        no = int(data_line_numbers(path)[bad[0]])
        raise FormatError(path, "quaternion qx qy qz qw is zero", line=no)
    R = geometry.rot_from_quat(q)
    r, p, y = geometry.euler_from_rot(R)
    poses = np.column_stack([t[:, 1:4], r, p, y])
    _check_positions(path, t[:, 1:4], lambda: data_line_numbers(path))
    return Trajectory(t[:, 0], poses, None, name=path.stem, meta={"source_format": "tum"})


def read_kitti(path, times=None) -> Trajectory:
    path = Path(path)
    t = read_numeric_table(path, 12, what="pose")
    T = np.zeros((len(t), 4, 4))
    T[:, :3, :] = t.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    _check_rotations(path, T[:, :3, :3], data_line_numbers(path))
    _check_positions(path, T[:, :3, 3], lambda: data_line_numbers(path))
    if times is not None:
        ts = read_numeric_table(times, 1, what="timestamp")[:, 0]
        if len(ts) != len(t):
            raise FormatError(times, f"{len(ts)} timestamps for {len(t)} poses in {path}")
    else:
        ts = np.arange(len(t), dtype=np.float64)
    return Trajectory.from_matrices(ts, T, indices=np.arange(len(t)), name=path.stem,
                                    meta={"source_format": "kitti", "timestamps_from": "times file" if times else "line index"})


def _csv_header(path):
    for no, line in iter_data_lines(path):
        names = [c.strip().strip("\"'").strip().lower() for c in line.split(",")]
        return no, names
    raise FormatError(path, "empty file: no header line")


def read_csv_trajectory(path) -> Trajectory:
    path = Path(path)
    header_no, names = _csv_header(path)
    col = {}
    for k, name in enumerate(names):
        base, deg = (name[:-4], True) if name.endswith("_deg") else (name, False)
        for key, aliases in _CSV_ALIASES.items():
            if base in aliases:
                if key in col:
                    raise FormatError(path, f"column {key!r} given twice", line=header_no)
                col[key] = (k, deg)
    missing = [k for k in ("x", "y", "z", "roll", "pitch", "yaw") if k not in col]
    if missing:
        raise FormatError(path, f"header lacks column(s) {', '.join(missing)} "
                                f"(expected index,x,y,z,roll,pitch,yaw[,timestamp])", line=header_no)
    t = read_numeric_table(path, len(names), delimiter=",", skip_lines=header_no, what="pose")

    def get(key):
        k, deg = col[key]
        return np.radians(t[:, k]) if deg else t[:, k]

    poses = np.column_stack([get(k) for k in ("x", "y", "z", "roll", "pitch", "yaw")])
    _check_positions(path, poses[:, :3], lambda: data_line_numbers(path, skip_lines=header_no))
    indices = None
    if "index" in col:
        raw = t[:, col["index"][0]]
        lines = None
        bad = np.flatnonzero((raw != np.round(raw)) | (raw < 1))
        if len(bad):
            lines = data_line_numbers(path, skip_lines=header_no)
            raise FormatError(path, f"index {float(raw[bad[0]])!r} is not a scan number (integer >= 1)",
                              line=int(lines[bad[0]]), field="index")
        indices = ranges.scan_index(raw.astype(np.int64))
    if "timestamp" in col:
        ts = t[:, col["timestamp"][0]]
    else:
        ts = (indices if indices is not None else np.arange(len(t))).astype(np.float64)
    return Trajectory(ts, poses, indices, name=path.stem,
                      meta={"source_format": "csv", "timestamps_from": "column" if "timestamp" in col else "index"})


@dataclass
class FramesFile:
    """The pose history of one scan from a 3DTK `.frames` file (our frame, metres)."""

    index: int  # 0-based (= NNN of scanNNN)
    matrices: np.ndarray  # (K, 4, 4)
    types: np.ndarray  # (K,) int: 0 invalid, 1 ICP, 2 ICP inactive, 3 LUM, 4 ELCH

    @property
    def final(self) -> np.ndarray:
        return self.matrices[-1]


def read_frames_file(path, index: int | None = None) -> FramesFile:
    path = Path(path)
    t = read_numeric_table(path, (16, 17), what="frame")
    lines = data_line_numbers(path)
    T_uos = uos_frame.opengl_to_matrix(t[:, :16])
    bottom = np.abs(T_uos[:, 3, :] - [0, 0, 0, 1]).max(axis=1)
    bad = np.flatnonzero(bottom > 1e-6)
    if len(bad):
        raise FormatError(path, "matrix is not homogeneous (values 4, 8, 12 must be 0 and 16 must be 1)",
                          line=int(lines[bad[0]]))
    _check_rotations(path, T_uos[:, :3, :3], lines)
    types = t[:, 16].astype(np.int64) if t.shape[1] == 17 else np.zeros(len(t), dtype=np.int64)
    if index is None:
        m = _SCAN_FILE.match(path.name)
        index = int(m.group(1)) if m else 0
    return FramesFile(index, uos_frame.matrix_uos_to_ours(T_uos), types)


def _folder_files(folder: Path, kind: str):
    if not folder.is_dir():
        raise FormatError(folder, f"not a folder of scanNNN.{kind} files")
    files = _scan_files(folder, kind)
    if not files:
        raise FormatError(folder, f"no scanNNN.{kind} files in this folder")
    return files


def read_frames_folder(path, history: bool = False) -> Trajectory:
    """3DTK folder of `scanNNN.frames` (or one such file): final poses per scan.

    With history=True, meta['history'] holds per scan the (K, 6) pose history and
    meta['history_types'] the (K,) type codes. A single `.frames` file reads as one pose
    (its final one) unless history=True, where its history is in meta as well.
    """
    path = Path(path)
    files = [(None, path)] if path.is_file() else _folder_files(path, "frames")
    frames = [read_frames_file(p, idx) for idx, p in files]
    idx = np.array([f.index for f in frames], dtype=np.int64)
    T = np.stack([f.final for f in frames])
    _check_positions(path, T[:, :3, 3], files=[p for _, p in files])
    meta = {"source_format": "frames", "timestamps_from": "index",
            "final_types": np.array([int(f.types[-1]) for f in frames])}
    if history:
        meta["history"] = [geometry.matrix_to_pose(f.matrices) for f in frames]
        meta["history_types"] = [f.types for f in frames]
    return Trajectory.from_matrices(idx.astype(np.float64), T, indices=idx, name=path.stem, meta=meta)


def read_pose_folder(path) -> Trajectory:
    """3DTK folder of `scanNNN.pose` files (or a single `.pose` file)."""
    path = Path(path)
    if path.is_file():
        m = _SCAN_FILE.match(path.name)
        files = [(int(m.group(1)) if m else 0, path)]
    else:
        files = _folder_files(path, "pose")
    idx = np.array([i for i, _ in files], dtype=np.int64)
    poses = np.stack([read_uos_pose(p) for _, p in files])
    _check_positions(path, poses[:, :3], files=[p for _, p in files])
    return Trajectory(idx.astype(np.float64), poses, idx, name=path.stem,
                      meta={"source_format": "pose", "timestamps_from": "index"})


# ---------------------------------------------------------------- single 3DTK poses, rts odometry
# (point-cloud readers and writers use these for the `.pose` beside a uos scan)

def read_uos_pose_raw(path) -> tuple[np.ndarray, np.ndarray]:
    """3DTK `.pose`: rPos (cm) and rPosTheta (degrees), as written (uos frame)."""
    path = Path(path)
    values: list[float] = []
    last = 0
    for no, line in iter_data_lines(path, comments=None):
        fields = line.split()
        if len(values) + len(fields) > 6:
            raise FormatError(path, "more than 6 numbers (expected x y z in cm on line 1, "
                                    "theta_x theta_y theta_z in degrees on line 2)", line=no)
        values += parse_fields(path, no, fields)
        last = no
    if not values:
        raise FormatError(path, "empty pose file: expected x y z (cm) and theta_x theta_y theta_z (deg)")
    if len(values) < 6:
        raise FormatError(path, f"truncated pose: {len(values)} of 6 numbers", line=last)
    return np.array(values[:3]), np.array(values[3:])


def read_uos_pose(path) -> np.ndarray:
    """3DTK `.pose` file -> our (6,) pose (m, rad)."""
    rpos, theta_deg = read_uos_pose_raw(path)
    return uos_frame.uos_pose_to_pose(rpos, np.radians(theta_deg))


def uos_pose_text(pose) -> str:
    """Our (6,) pose as the text of a 3DTK `.pose` file (cm / degrees, uos frame)."""
    rpos, theta = uos_frame.pose_to_uos_pose(np.zeros(6) if pose is None else pose)
    x, y, z = rpos
    tx, ty, tz = np.degrees(theta)
    return f"{x:.6f} {y:.6f} {z:.6f}\n{tx:.8f} {ty:.8f} {tz:.8f}\n"


def write_uos_pose(path, pose) -> Path:
    return write_text_atomic(path, uos_pose_text(pose))


def read_rts_odometry(path, time_scale: float = 1.0) -> Trajectory:
    """rts `odometry_0_sync_interpol.dat`: one line per scan (line k belongs to scan3d_0_k).

    Columns, as read by 3DTK's rts reader: timestamp, position (z_uos, x_uos, y_uos) in
    mm, then theta_x, theta_z, theta_y in radians (uos frame). Returned with indices 0..N-1
    and timestamps * `time_scale` (the recordings' time unit is not documented; 1.0 keeps
    the file's numbers).
    """
    path = Path(path)
    t = read_numeric_table(path, 7, what="odometry")
    rpos_cm = np.stack([t[:, 2], t[:, 3], t[:, 1]], axis=1) / 10.0
    theta = np.stack([t[:, 4], t[:, 6], t[:, 5]], axis=1)
    poses = uos_frame.uos_pose_to_pose(rpos_cm, theta)
    _check_positions(path, poses[:, :3], lambda: data_line_numbers(path))
    return Trajectory(t[:, 0] * time_scale, poses, np.arange(len(t)), name=path.stem,
                      meta={"source_format": "rts"})


# ---------------------------------------------------------------- writing

def _fmt_from_path(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".txt", ".tum"):
        return "tum"
    if suffix in (".kitti", ".csv"):
        return suffix[1:]
    if suffix == "" or path.is_dir():
        return "frames"
    raise ValueError(f"{path}: cannot tell the trajectory format from the extension; give fmt "
                     f"({', '.join(WRITE_FORMATS)})")


def write_trajectory(traj: Trajectory, path, fmt: str | None = None, **kw) -> Path:
    """Write a trajectory; fmt from the extension (.txt/.tum -> tum, .kitti -> kitti,
    .csv -> csv, a folder -> frames; 'pose' for a folder of .pose files)."""
    path = Path(path)
    fmt = (fmt or _fmt_from_path(path)).lower()
    if not np.isfinite(traj.poses).all() or not np.isfinite(traj.timestamps).all():
        raise ValueError(f"{path}: refusing to write non-finite poses or timestamps")
    writers = {"tum": write_tum, "kitti": write_kitti, "csv": write_csv_trajectory,
               "frames": write_frames_folder, "pose": write_pose_folder}
    if fmt not in writers:
        raise ValueError(f"{path}: cannot write trajectory format {fmt!r}; writable: {', '.join(WRITE_FORMATS)}")
    return writers[fmt](traj, path, **kw)


def write_tum(traj: Trajectory, path) -> Path:
    q = geometry.quat_from_rot(geometry.rot_from_euler(traj.poses[:, 3], traj.poses[:, 4], traj.poses[:, 5]))
    rows = np.column_stack([traj.timestamps, traj.poses[:, :3], q]).reshape(-1, 8)
    row = "%.9f " + " ".join(["%.9f"] * 3) + " " + " ".join(["%.12f"] * 4) + "\n"
    text = "# timestamp tx ty tz qx qy qz qw\n" + (row * len(rows)) % tuple(rows.ravel().tolist())
    return write_text_atomic(path, text)


def write_kitti(traj: Trajectory, path, times=None) -> Path:
    """12 numbers per line; the timestamps go to `times` (a path) if given."""
    T = traj.matrices()[:, :3, :].reshape(-1, 12)
    write_text_atomic(path, format_rows(T, "%.12e"))
    if times is not None:
        write_text_atomic(times, format_rows(traj.timestamps.reshape(-1, 1), "%.9f"))
    return Path(path)


def write_csv_trajectory(traj: Trajectory, path) -> Path:
    """`index,timestamp,x,y,z,roll,pitch,yaw` (index = 1-based scan number; omitted
    when the trajectory has no indices)."""
    cols, names, fmts = [], [], []
    if traj.indices is not None:
        cols.append(ranges.scan_number(traj.indices).astype(np.float64))
        names.append("index")
        fmts.append("%d")
    cols.append(traj.timestamps)
    names.append("timestamp")
    fmts.append("%.9f")
    cols += [traj.poses[:, k] for k in range(6)]
    names += ["x", "y", "z", "roll", "pitch", "yaw"]
    fmts += ["%.9f"] * 3 + ["%.12f"] * 3
    rows = np.column_stack(cols).reshape(len(traj), -1)
    row = ",".join(fmts) + "\n"
    return write_text_atomic(path, ",".join(names) + "\n" + (row * len(rows)) % tuple(rows.ravel().tolist()))


def _scan_indices(traj: Trajectory) -> np.ndarray:
    idx = np.arange(len(traj)) if traj.indices is None else traj.indices
    if len(np.unique(idx)) != len(idx) or (len(idx) and idx.min() < 0):
        raise ValueError(f"trajectory {traj.name!r}: scan indices must be unique and >= 0 to write a 3DTK folder")
    return idx


def _write_folder(path: Path, files: dict[str, str]) -> Path:
    """Write files into `path`: a new folder appears complete (temp folder, then rename);
    into an existing folder each file is written atomically."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path}: exists and is not a folder")
    if path.is_dir():
        for name, text in files.items():
            write_text_atomic(path / name, text)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        for name, text in files.items():
            (tmp / name).write_text(text, encoding="utf-8")
        os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def write_frames_folder(traj: Trajectory, path, frame_type: int = 1, history: bool = True) -> Path:
    """One `scanNNN.frames` per pose (cm, uos frame, column-major). With history=True and a
    meta['history'] from read_frames_folder, the whole history is written back."""
    path = Path(path)
    idx = _scan_indices(traj)
    T_uos = uos_frame.matrix_ours_to_uos(traj.matrices())
    hist = traj.meta.get("history") if history else None
    hist_types = traj.meta.get("history_types")
    files = {}
    for k, i in enumerate(idx):
        if hist is not None and len(hist) == len(traj):
            Ms = uos_frame.matrix_ours_to_uos(geometry.pose_to_matrix(np.asarray(hist[k])))
            types = np.asarray(hist_types[k]) if hist_types is not None else np.full(len(Ms), frame_type)
        else:
            Ms, types = T_uos[k:k + 1], np.array([frame_type])
        rows = uos_frame.matrix_to_opengl(Ms)
        files[f"scan{int(i):03d}.frames"] = "".join(
            " ".join(f"{v:.10g}" for v in r) + f" {int(t)}\n" for r, t in zip(rows, types))
    return _write_folder(path, files)


def write_pose_folder(traj: Trajectory, path) -> Path:
    path = Path(path)
    idx = _scan_indices(traj)
    files = {}
    for k, i in enumerate(idx):
        files[f"scan{int(i):03d}.pose"] = uos_pose_text(traj.poses[k])
    return _write_folder(path, files)


# ---------------------------------------------------------------- description

def describe_trajectory(path, fmt: str | None = None) -> dict:
    """Summary for `refpath info`: format, n_poses, extent, duration, path length."""
    path = Path(path)
    fmt = fmt or detect_trajectory_format(path)
    traj = read_trajectory(path, fmt)
    xyz = traj.xyz
    out = {
        "format": traj.meta.get("source_format", fmt),
        "n_poses": len(traj),
        "extent": {"min": xyz.min(axis=0).round(4).tolist(), "max": xyz.max(axis=0).round(4).tolist()},
        "duration": float(traj.timestamps[-1] - traj.timestamps[0]) if len(traj) else 0.0,
        "t_start": float(traj.timestamps[0]) if len(traj) else None,
        "t_end": float(traj.timestamps[-1]) if len(traj) else None,
        "length": float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum()),
        "has_indices": traj.indices is not None,
    }
    if traj.meta.get("timestamps_from") in ("index", "line index"):
        out["timestamps_from"] = traj.meta["timestamps_from"]
    return out
