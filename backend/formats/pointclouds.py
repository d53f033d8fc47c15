"""Point cloud files: uos (3DTK), rts (Hannover ScanDrive), xyz, PLY, PCD, LAS/LAZ.

Every reader returns a PointCloud in metres in our right-handed x-forward / y-left /
z-up frame (float32), converting units and axes at this boundary (see uos_frame.py for
the uos/3DTK convention). Georeferenced clouds (LAS, large coordinates) keep float32
precision by subtracting an `offset` (float64, absolute = points + offset).
Text readers raise FormatError naming file and line; binary ones name the file and
the record. Writers write a temporary file and rename it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError
from . import uos_frame
from ._textio import (
    atomic_path,
    data_line_numbers,
    first_line,
    format_rows,
    iter_data_lines,
    parse_fields,
    read_numeric_table,
    write_text_atomic,
)
from .scan_names import RTS_SCAN

# A uos scan's pose lives in a `.pose` file beside it: a trajectory file, read and written there
# (the rts odometry and raw-pose names stay importable from here).
from .trajectories import (  # noqa: F401
    RTS_ODOMETRY_NAME,
    read_rts_odometry,
    read_uos_pose,
    read_uos_pose_raw,
    uos_pose_text,
    write_uos_pose,
)

FORMATS = ("uos", "rts", "xyz", "ply", "pcd", "las", "laz")
WRITE_FORMATS = ("uos", "xyz", "ply", "pcd", "las")
RTS_INVALID = 0x10  # rts type flag bit of points without a valid measurement
# Coordinates larger than this (m) lose float32 precision below ~1 cm: subtract an offset.
OFFSET_THRESHOLD = 1e5
MAX_COORDINATE_M = 1e9  # |coordinate| beyond this is a broken file (Earth's radius is 6.4e6 m)
FLOAT32_MAX = float(np.finfo(np.float32).max)

_UOS_HEADER = re.compile(r"^\s*\d+\s*x\s*\d+\s*$", re.IGNORECASE)
_EXT = {".xyz": "xyz", ".ply": "ply", ".pcd": "pcd", ".las": "las", ".laz": "laz"}
_INTENSITY_NAMES = ("intensity", "scalar_intensity", "reflectance", "scalar_reflectance", "remission")


@dataclass
class PointCloud:
    points: np.ndarray  # (N, 3) float32 metres, our frame
    intensity: np.ndarray | None = None  # (N,) float32
    pose: np.ndarray | None = None  # (6,) float64 scan pose (uos .pose beside the file)
    source_format: str = ""
    offset: np.ndarray | None = None  # (3,) float64; absolute coordinates = points + offset
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.points = np.ascontiguousarray(np.asarray(self.points, dtype=np.float32).reshape(-1, 3))
        if self.intensity is not None:
            self.intensity = np.asarray(self.intensity, dtype=np.float32).reshape(-1)
            if len(self.intensity) != len(self.points):
                raise ValueError(f"{len(self.intensity)} intensities for {len(self.points)} points")
        if self.pose is not None:
            self.pose = np.asarray(self.pose, dtype=np.float64).reshape(6)
        if self.offset is not None:
            self.offset = np.asarray(self.offset, dtype=np.float64).reshape(3)

    def __len__(self) -> int:
        return len(self.points)

    def absolute_points(self) -> np.ndarray:
        """(N, 3) float64 points with the offset added back."""
        p = self.points.astype(np.float64)
        return p if self.offset is None else p + self.offset


def _cloud(points64, intensity, fmt, pose=None, meta=None, path=None, lines=None) -> PointCloud:
    """Build a PointCloud from float64 points, moving large coordinates to an offset.

    With `path`: absurd values (see _check_magnitudes) are a FormatError naming the file
    and, with `lines` (a callable giving each point's line number), the line."""
    if path is not None:
        _check_magnitudes(path, points64, intensity, lines)
    offset = None
    if len(points64) and np.abs(points64).max() > OFFSET_THRESHOLD:
        offset = np.floor(points64.min(axis=0))
        points64 = points64 - offset
    return PointCloud(points64, intensity, pose, fmt, offset, meta or {})


def _check_magnitudes(path, points64, intensity, lines) -> None:
    # float32 storage would turn 1e300 into inf silently; no scene is 10^9 m across.
    big = np.abs(np.asarray(points64, np.float64)) > MAX_COORDINATE_M
    bad = np.flatnonzero(big.any(axis=1)) if big.ndim == 2 else np.zeros(0, np.int64)
    what = f"coordinate beyond ±{MAX_COORDINATE_M:g} m"
    if not len(bad) and intensity is not None:
        bad = np.flatnonzero(np.abs(np.asarray(intensity, np.float64)) > FLOAT32_MAX)
        what = "intensity beyond the float32 range"
    if len(bad):
        k = int(bad[0])
        value = points64[k] if what.startswith("coordinate") else intensity[k]
        raise FormatError(path, f"point {k}: {what} ({np.array2string(np.asarray(value), precision=3)})",
                          line=int(lines()[k]) if lines is not None else None)


# ---------------------------------------------------------------- detection

def detect_pointcloud_format(path) -> str | None:
    """'uos' | 'rts' | 'xyz' | 'ply' | 'pcd' | 'las' | 'laz' from the name (and magic bytes), else None."""
    p = Path(path)
    if p.is_dir():
        return None
    name = p.name
    if RTS_SCAN.match(name):
        return "rts"
    suffix = p.suffix.lower()
    if suffix == ".3d":
        return "uos"
    if suffix in _EXT:
        return _EXT[suffix]
    if p.is_file():  # unknown extension: look at the magic bytes
        with open(p, "rb") as f:
            head = f.read(16)
        if head.startswith(b"ply"):
            return "ply"
        if head.startswith(b"LASF"):
            return "las"
        if head.startswith((b"# .PCD", b"VERSION")):
            return "pcd"
    return None


# ---------------------------------------------------------------- reading

def read_pointcloud(path, fmt: str | None = None, **kw) -> PointCloud:
    """Read any supported point cloud file; `fmt` overrides detection."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such point cloud file")
    fmt = (fmt or detect_pointcloud_format(path) or "").lower()
    readers = {"uos": read_uos, "rts": read_rts_scan, "xyz": read_xyz, "ply": read_ply,
               "pcd": read_pcd, "las": read_las, "laz": read_las}
    if fmt not in readers:
        raise FormatError(path, f"unknown point cloud format {fmt or '(not detected)'}; "
                                f"known: {', '.join(FORMATS)}")
    return readers[fmt](path, **kw)


def _has_uos_header(path) -> bool:
    return bool(_UOS_HEADER.match(first_line(path)))


def read_uos(path, intensity_column: int | None = 3, read_pose: bool = True) -> PointCloud:
    """uos `scanNNN.3d`: `x y z [more]` per line in cm, uos frame, optional header `W x H`.

    Column `intensity_column` (0-based; 3 = the reflectance of uosr files) becomes the
    intensity when present. The pose comes from `scanNNN.pose` beside it, if there.
    """
    path = Path(path)
    skip = 1 if _has_uos_header(path) else 0
    table = read_numeric_table(path, range(3, 64), skip_lines=skip, what="point")
    points = uos_frame.points_uos_to_ours(table[:, :3])
    intensity = None
    if intensity_column is not None and table.shape[1] > intensity_column >= 3:
        intensity = table[:, intensity_column]
    pose = None
    pose_path = path.with_suffix(".pose")
    if read_pose and pose_path.is_file():
        pose = read_uos_pose(pose_path)
    meta = {"header": first_line(path).strip()} if skip else {}
    return _cloud(points, intensity, "uos", pose, meta, path=path,
                  lines=lambda: data_line_numbers(path, skip_lines=skip))


def read_rts_scan(path) -> PointCloud:
    """rts `scan3d_0_N.3d`: 6 columns (3 coordinates in mm, type flag, 2 unused).

    Points whose flag has bit 0x10 are invalid and dropped. As in 3DTK's rts reader:
    z_uos = c1/10, x_uos = c2/10, y_uos = -c3/10 (cm), then the uos -> ours conversion.
    """
    path = Path(path)
    table = read_numeric_table(path, 6, what="point")
    flags = table[:, 3]
    bad = np.flatnonzero(flags != np.round(flags))
    if len(bad):
        no = int(data_line_numbers(path)[bad[0]])
        raise FormatError(path, f"column 4 (type flag): {float(flags[bad[0]])!r} is not an integer", line=no)
    valid = (flags.astype(np.int64) & RTS_INVALID) == 0
    t = table[valid]
    uos_cm = np.stack([t[:, 1] / 10.0, -t[:, 2] / 10.0, t[:, 0] / 10.0], axis=1)
    return _cloud(uos_frame.points_uos_to_ours(uos_cm), None, "rts", path=path,
                  lines=lambda: data_line_numbers(path)[valid],
                  meta={"n_invalid": int((~valid).sum()), "n_lines": len(table)})


def read_xyz(path) -> PointCloud:
    """`.xyz`: `x y z [intensity]` per line in metres, our frame (more columns are ignored)."""
    path = Path(path)
    table = read_numeric_table(path, range(3, 64), what="point")
    intensity = table[:, 3] if table.shape[1] >= 4 else None
    return _cloud(table[:, :3], intensity, "xyz", path=path, lines=lambda: data_line_numbers(path))


def _check_finite_points(path, pts, what_record, ascii_lines=None):
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if len(bad):
        k = int(bad[0])
        if ascii_lines is not None:
            raise FormatError(path, f"non-finite coordinate in {what_record} {k}", line=int(ascii_lines[k]))
        raise FormatError(path, f"non-finite coordinate in {what_record} {k}")


def _open3d_read(path, fmt: str):
    import open3d as o3d

    pcd = o3d.t.io.read_point_cloud(str(path), format=fmt)
    if "positions" not in pcd.point:
        raise FormatError(path, f"Open3D could not read this {fmt.upper()} file (no points)")
    pts = pcd.point.positions.numpy().astype(np.float64)
    intensity = None
    keys = {k.lower(): k for k in pcd.point}
    for name in _INTENSITY_NAMES:
        if name in keys:
            intensity = pcd.point[keys[name]].numpy().reshape(len(pts), -1)[:, 0]
            break
    return pts, intensity


# --- PLY

_PLY_TYPES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2,
              "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4,
              "double": 8, "float64": 8}


def _read_header(path, end_marker: bytes, max_lines=500):
    """(header lines as str, byte length of the header) of PLY/PCD files."""
    lines, size = [], 0
    with open(path, "rb") as f:
        for _ in range(max_lines):
            raw = f.readline()
            if not raw:
                break
            size += len(raw)
            lines.append(raw.decode("latin-1").strip())
            if raw.strip().upper().startswith(end_marker):
                return lines, size
    return lines, None


def _ply_header(path):
    lines, size = _read_header(path, b"END_HEADER")
    if not lines or lines[0] != "ply":
        raise FormatError(path, "not a PLY file (first line is not 'ply')", line=1)
    if size is None:
        raise FormatError(path, "PLY header has no 'end_header' line (truncated?)", line=len(lines))
    fmt, elements = None, []
    for no, line in enumerate(lines, start=1):
        w = line.split()
        if not w or w[0] in ("comment", "obj_info", "ply", "end_header"):
            continue
        if w[0] == "format" and len(w) >= 2:
            fmt = w[1]
        elif w[0] == "element" and len(w) == 3:
            try:
                count = int(w[2])
            except ValueError:
                raise FormatError(path, f"element count {w[2]!r} is not an integer", line=no) from None
            _check_count(path, count, f"element {w[1]}", no)
            elements.append({"name": w[1], "count": count, "props": [], "has_list": False, "line": no})
        elif w[0] == "property" and elements:
            if len(w) >= 2 and w[1] == "list":
                elements[-1]["has_list"] = True
                elements[-1]["props"].append((w[-1], None))
            elif len(w) == 3 and w[1] in _PLY_TYPES:
                elements[-1]["props"].append((w[2], _PLY_TYPES[w[1]]))
            else:
                raise FormatError(path, f"bad property line {line!r}", line=no)
        else:
            raise FormatError(path, f"unexpected header line {line!r}", line=no)
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(path, f"unknown PLY format {fmt!r}")
    return fmt, elements, size, len(lines)


def read_ply(path) -> PointCloud:
    """PLY (ASCII or binary) via Open3D, after checking the body against the header
    (column counts per line for ASCII, byte length for binary) so that bad files fail clearly."""
    path = Path(path)
    fmt, elements, header_size, header_lines = _ply_header(path)
    vertex = next((e for e in elements if e["name"] == "vertex"), None)
    if vertex is None or vertex["count"] == 0:
        raise FormatError(path, "PLY file has no vertices")
    names = [n for n, _ in vertex["props"]]
    if not {"x", "y", "z"} <= set(names):
        raise FormatError(path, "PLY vertex element lacks x, y, z properties", line=vertex["line"])
    ascii_lines = None
    if fmt == "ascii":
        _check_count(path, vertex["count"], "element vertex", vertex["line"], ascii_size=path.stat().st_size - header_size)
        ascii_lines = _check_ply_ascii(path, elements, vertex, header_lines)
    else:
        _check_ply_binary_size(path, elements, header_size)
    pts, intensity = _open3d_read(path, "ply")
    if len(pts) != vertex["count"]:
        raise FormatError(path, f"Open3D read {len(pts)} of {vertex['count']} vertices")
    _check_finite_points(path, pts, "vertex", ascii_lines)
    return _cloud(pts, intensity, "ply", path=path, lines=None if ascii_lines is None else lambda: ascii_lines)


def _check_count(path, n: int, what: str, line: int, ascii_size: int | None = None) -> None:
    """A header's element/point count: not negative and, for an ASCII body of
    `ascii_size` bytes, not more lines than the body could hold (checked before anything
    is allocated for them)."""
    if n < 0:
        raise FormatError(path, f"{what}: negative count {n}", line=line)
    if ascii_size is not None and n > max(ascii_size, 0) // 2 + 1:
        raise FormatError(path, f"{what}: the header claims {n} points but the {ascii_size}-byte body can hold "
                                f"at most {max(ascii_size, 0) // 2 + 1} lines", line=line)


def _check_ply_ascii(path, elements, vertex, header_lines):
    """Validate the ASCII vertex lines; returns their file line numbers."""
    n_before = 0
    for e in elements:
        if e is vertex:
            break
        n_before += e["count"]
    want = len(vertex["props"])
    xyz_cols = [i for i, (n, _) in enumerate(vertex["props"]) if n in ("x", "y", "z")]
    line_nos = np.empty(vertex["count"], dtype=np.int64)
    k, no = -n_before, header_lines
    with open(path, encoding="latin-1") as f:
        for no, line in enumerate(f, start=1):
            if no <= header_lines:
                continue
            if k >= 0:
                if k >= vertex["count"]:
                    break
                fields = line.split()
                if not vertex["has_list"] and len(fields) != want:
                    raise FormatError(path, f"{len(fields)} values, expected {want} (vertex {k})", line=no)
                parse_fields(path, no, [fields[i] for i in xyz_cols if i < len(fields)],
                             what="coordinate", names=["x", "y", "z"])
                line_nos[k] = no
            k += 1
    if k < vertex["count"]:
        raise FormatError(path, f"truncated: {max(k, 0)} of {vertex['count']} vertex lines", line=no)
    return line_nos


def _check_ply_binary_size(path, elements, header_size):
    need = 0
    for e in elements:
        if e["has_list"]:
            break  # list sizes vary; what comes before is still checked
        need += e["count"] * sum(s for _, s in e["props"])
    have = path.stat().st_size - header_size
    if have < need:
        raise FormatError(path, f"truncated: {have} bytes of data, the header needs at least {need}")


# --- PCD

def read_pcd(path) -> PointCloud:
    """PCD via Open3D, after checking the header and body size (ASCII: per line).

    Points with NaN coordinates are PCL's marker for 'no return' in organised clouds;
    they are dropped (counted in meta['n_nan']), whereas infinities are an error.
    """
    path = Path(path)
    lines, header_size = _read_header(path, b"DATA")
    if header_size is None:
        raise FormatError(path, "PCD header has no DATA line (not a PCD file or truncated)", line=len(lines) or None)
    h = {}
    for no, line in enumerate(lines, start=1):
        if line.startswith("#") or not line:
            continue
        w = line.split()
        h[w[0].upper()] = (w[1:], no)
    for key in ("FIELDS", "SIZE", "COUNT", "POINTS", "DATA"):
        if key not in h and key != "COUNT":
            raise FormatError(path, f"PCD header lacks {key}")
    fields = [f.lower() for f in h["FIELDS"][0]]
    if not {"x", "y", "z"} <= set(fields):
        raise FormatError(path, "PCD has no x y z fields", line=h["FIELDS"][1])
    try:
        n = int(h["POINTS"][0][0])
        sizes = [int(s) for s in h["SIZE"][0]]
        counts = [int(c) for c in h["COUNT"][0]] if "COUNT" in h else [1] * len(fields)
    except (ValueError, IndexError):
        raise FormatError(path, "bad POINTS, SIZE or COUNT in the PCD header") from None
    if n == 0:
        raise FormatError(path, "PCD file has no points", line=h["POINTS"][1])
    data = h["DATA"][0][0].lower() if h["DATA"][0] else ""
    _check_count(path, n, "POINTS", h["POINTS"][1],
                 ascii_size=path.stat().st_size - header_size if data == "ascii" else None)
    if any(v < 0 for v in sizes + counts):
        raise FormatError(path, "negative SIZE or COUNT in the PCD header", line=h["SIZE"][1])
    ascii_lines = None
    if data == "ascii":
        want = sum(counts)
        ascii_lines = np.empty(n, dtype=np.int64)
        k, no = 0, len(lines)
        for no, line in iter_data_lines(path, comments=None, skip_lines=len(lines)):
            if k >= n:
                break
            w = line.split()
            if len(w) != want:
                raise FormatError(path, f"{len(w)} values, expected {want} (point {k})", line=no)
            xyz = [w[sum(counts[:fields.index(c)])] for c in ("x", "y", "z")]
            for c, tok in zip("xyz", xyz):
                if tok.strip().lower() != "nan":
                    parse_fields(path, no, [tok], what="coordinate", names=[c])
            ascii_lines[k] = no
            k += 1
        if k < n:
            raise FormatError(path, f"truncated: {k} of {n} point lines", line=no)
    elif data == "binary":
        need = n * sum(s * c for s, c in zip(sizes, counts))
        have = path.stat().st_size - header_size
        if have < need:
            raise FormatError(path, f"truncated: {have} bytes of data, the header needs {need}")
    elif data != "binary_compressed":
        raise FormatError(path, f"unknown PCD DATA type {data!r}", line=h["DATA"][1])
    pts, intensity = _open3d_read(path, "pcd")
    if len(pts) != n:
        raise FormatError(path, f"Open3D read {len(pts)} of {n} points")
    nan = np.isnan(pts).any(axis=1)
    keep = ~nan
    if ascii_lines is not None:
        ascii_lines = ascii_lines[keep]
    pts = pts[keep]
    intensity = None if intensity is None else intensity[keep]
    _check_finite_points(path, pts, "point", ascii_lines)
    if not len(pts):
        raise FormatError(path, "all PCD points are NaN")
    return _cloud(pts, intensity, "pcd", meta={"n_nan": int(nan.sum())}, path=path,
                  lines=None if ascii_lines is None else lambda: ascii_lines)


# --- LAS / LAZ

def read_las(path) -> PointCloud:
    """LAS/LAZ via laspy (LAZ needs the lazrs backend). Coordinates are taken as they are
    (projected metres, assumed z up); large ones go into `offset`."""
    import laspy

    path = Path(path)
    try:
        las = laspy.read(path)
        pts = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1).astype(np.float64)
        intensity = np.asarray(las.intensity, dtype=np.float32) if "intensity" in las.point_format.dimension_names else None
        n_header = int(las.header.point_count)
    except FormatError:
        raise
    except Exception as e:  # noqa: BLE001 - laspy raises several types for broken files
        raise FormatError(path, f"laspy could not read the file: {type(e).__name__}: {e}") from None
    if len(pts) != n_header:
        raise FormatError(path, f"truncated: {len(pts)} of {n_header} point records")
    if not len(pts):
        raise FormatError(path, "LAS file has no points")
    crs = None
    try:
        c = las.header.parse_crs()
        crs = c.to_string() if c is not None else None
    except Exception:  # noqa: BLE001 - a CRS we cannot parse is just unknown
        crs = None
    return _cloud(pts, intensity, "laz" if path.suffix.lower() == ".laz" else "las", meta={"crs": crs}, path=path)


# ---------------------------------------------------------------- writing

def write_pointcloud(path, points, fmt: str | None = None, intensity=None, pose=None) -> Path:
    """Write points (N, 3 metres, our frame) or a PointCloud; fmt from the extension.

    uos writes `scanNNN.3d` (cm, uos frame; intensity as a 4th column) and the `.pose`
    beside it (the given pose, or the cloud's, or zero); xyz writes `x y z [intensity]`
    in metres; ply/pcd go through Open3D (binary); las through laspy (1 mm resolution,
    intensity rounded and clipped to uint16). Large coordinates are written absolute.
    """
    path = Path(path)
    offset = None
    if isinstance(points, PointCloud):
        intensity = points.intensity if intensity is None else intensity
        pose = points.pose if pose is None else pose
        offset = points.offset
        points = points.points
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if offset is not None:
        pts = pts + offset
    if intensity is not None:
        intensity = np.asarray(intensity, dtype=np.float64).reshape(-1)
        if len(intensity) != len(pts):
            raise ValueError(f"{len(intensity)} intensities for {len(pts)} points")
    if not np.isfinite(pts).all():
        raise ValueError(f"{path}: refusing to write non-finite point coordinates")
    fmt = (fmt or detect_pointcloud_format(path) or "").lower()
    if fmt == "uos":
        return write_uos(path, pts, intensity, pose)
    if fmt == "xyz":
        cols = pts if intensity is None else np.column_stack([pts, intensity])
        fmts = ["%.6f"] * 3 + ([] if intensity is None else ["%.6g"])
        return write_text_atomic(path, _rows(cols, fmts))
    if fmt in ("ply", "pcd"):
        return _write_open3d(path, pts, intensity)
    if fmt == "las":
        return write_las(path, pts, intensity)
    raise ValueError(f"{path}: cannot write point cloud format {fmt or '(unknown extension)'}; "
                     f"writable: {', '.join(WRITE_FORMATS)}")


def _rows(values, fmts) -> str:
    if len(set(fmts)) == 1:
        return format_rows(values, fmts[0])
    row = " ".join(fmts) + "\n"
    return (row * len(values)) % tuple(np.asarray(values, float).ravel().tolist())


def write_uos(path, points_m, intensity=None, pose=None) -> Path:
    """uos `.3d` (cm, uos frame) plus `.pose` beside it."""
    path = Path(path)
    uos = uos_frame.points_ours_to_uos(points_m)
    cols, fmts = (uos, ["%.4f"] * 3) if intensity is None else (np.column_stack([uos, intensity]), ["%.4f"] * 3 + ["%.6g"])
    write_text_atomic(path, _rows(cols, fmts))
    write_uos_pose(path.with_suffix(".pose"), pose)
    return path


def _write_open3d(path, pts, intensity) -> Path:
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(pts.astype(np.float32))
    if intensity is not None:
        pcd.point.intensity = o3d.core.Tensor(intensity.astype(np.float32).reshape(-1, 1))
    with atomic_path(path) as tmp:
        if not o3d.t.io.write_point_cloud(str(tmp), pcd, write_ascii=False, compressed=False):
            raise OSError(f"{path}: Open3D failed to write")
    return path


def write_las(path, pts, intensity=None, scale: float = 0.001) -> Path:
    import laspy

    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([scale] * 3)
    header.offsets = np.floor(pts.min(axis=0)) if len(pts) else np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    if intensity is not None:
        las.intensity = np.clip(np.round(intensity), 0, 65535).astype(np.uint16)
    with atomic_path(path) as tmp:
        las.write(str(tmp))
    return path


# ---------------------------------------------------------------- description

def describe_pointcloud(path, fmt: str | None = None) -> dict:
    """Summary for `refpath info`: format, n_points, extent (metres, our frame), intensity, pose."""
    pc = read_pointcloud(path, fmt)
    pts = pc.absolute_points()
    out = {
        "format": pc.source_format,
        "n_points": len(pts),
        "extent": {"min": pts.min(axis=0).round(4).tolist(), "max": pts.max(axis=0).round(4).tolist()},
        "has_intensity": pc.intensity is not None,
        "pose": None if pc.pose is None else pc.pose.round(9).tolist(),
        "units": "m",
        "frame": "x forward, y left, z up",
    }
    for k in ("n_invalid", "n_nan", "crs", "header"):
        if k in pc.meta:
            out[k] = pc.meta[k]
    return out
