"""CARMEN 2D laser logs (`.clf`, plain, .gz or .bz2) and Kümmerle `.relations` files.

Records read: ODOM, FLASER, RLASER, ROBOTLASER1; PARAM, comments and other record types
are skipped. Every timestamp is the record's ipc_timestamp (the third token from the end),
which is what the relations files refer to.
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..algorithms import geometry
from ..algorithms.trajectory import Trajectory
from ..errors import FormatError
from ._textio import is_float

LASER_KINDS = ("FLASER", "RLASER", "ROBOTLASER1")
# SICK scanners report "no echo" as their maximum reading (81.83 m, 81.91 m in the
# Radish logs); FLASER records carry no maximum range, so readings at or beyond this
# are dropped when records are turned into points (CARMEN itself assumes 80 m).
DEFAULT_MAX_RANGE = 80.0


def open_text(path):
    """A text stream of a plain, .gz, .bz2 or .xz file (decided by the magic bytes)."""
    path = Path(path)
    with open(path, "rb") as f:
        magic = f.read(6)
    if magic[:2] == b"\x1f\x8b":
        raw = gzip.open(path, "rb")  # noqa: SIM115 - closed by the wrapper
    elif magic[:3] == b"BZh":
        raw = bz2.open(path, "rb")  # noqa: SIM115 - closed by the wrapper
    elif magic[:6] == b"\xfd7zXZ\x00":
        raw = lzma.open(path, "rb")  # noqa: SIM115 - closed by the wrapper
    else:
        raw = open(path, "rb")  # noqa: SIM115 - closed by the wrapper
    return io.TextIOWrapper(raw, encoding="utf-8", errors="replace")


def read_lines(path):
    """(line number, text) of a possibly compressed text file; truncated archives raise FormatError."""
    n = 0
    f = open_text(path)  # a missing or unreadable file raises its own OSError here
    try:
        with f:
            for n, line in enumerate(f, 1):
                yield n, line
    except (EOFError, OSError, lzma.LZMAError, zlib.error) as e:
        raise FormatError(path, f"truncated or corrupt compressed file after this line: {e}", line=n) from None


@dataclass
class CarmenLog:
    path: str
    odom_timestamps: np.ndarray  # (K,) float64
    odom_poses: np.ndarray  # (K, 3) x, y, theta (odometry frame)
    odom_velocities: np.ndarray  # (K, 3) tv m/s, rv rad/s, accel m/s^2
    laser_timestamps: np.ndarray  # (L,) float64
    laser_kinds: list[str]  # per record: FLASER | RLASER | ROBOTLASER1
    ranges: list[np.ndarray]  # per record (n_i,) float32 metres
    angles: list[np.ndarray]  # per record (n_i,) float32 radians, laser frame
    laser_poses: np.ndarray  # (L, 3) laser pose x, y, theta (corrected / world)
    robot_poses: np.ndarray  # (L, 3) robot odometry pose at the laser time
    max_ranges: np.ndarray  # (L,) float64: the sensor's maximum (NaN when the record gives none)
    params: dict = field(default_factory=dict)
    lines: np.ndarray | None = None  # (L,) int64 line number of each laser record

    def __repr__(self) -> str:  # the default one prints every range array
        return f"CarmenLog({self.path!r}, n_odometry={self.n_odometry}, n_laser={self.n_laser})"

    @property
    def n_laser(self) -> int:
        return len(self.laser_timestamps)

    @property
    def n_odometry(self) -> int:
        return len(self.odom_timestamps)

    def odometry(self) -> Trajectory:
        """The ODOM records as a 6D trajectory (z, roll, pitch = 0), in time order."""
        o = np.argsort(self.odom_timestamps, kind="stable")
        p = np.zeros((len(o), 6))
        p[:, 0], p[:, 1], p[:, 5] = self.odom_poses[o, 0], self.odom_poses[o, 1], self.odom_poses[o, 2]
        return Trajectory(self.odom_timestamps[o], p, name="odometry", meta={"source": self.path})

    def points(self, i: int, max_range: float | None = None, robot_frame: bool = True) -> np.ndarray:
        """Laser record i as (n, 3) float32 points, z = 0, invalid readings dropped.

        robot_frame: move them from the laser into the robot frame, using the difference of
        the record's laser pose and robot pose (zero for the Radish logs).
        """
        r, a = self.ranges[i], self.angles[i]
        mr = max_range if max_range is not None else (
            self.max_ranges[i] if np.isfinite(self.max_ranges[i]) else DEFAULT_MAX_RANGE)
        ok = (r > 0) & (r < mr)
        pts = np.zeros((int(ok.sum()), 3), np.float32)
        pts[:, 0] = r[ok] * np.cos(a[ok])
        pts[:, 1] = r[ok] * np.sin(a[ok])
        if robot_frame:
            rel = geometry.se2_relative(self.robot_poses[i], self.laser_poses[i])
            if np.any(np.abs(rel) > 1e-9):
                c, s = math.cos(rel[2]), math.sin(rel[2])
                x, y = pts[:, 0].copy(), pts[:, 1].copy()
                pts[:, 0] = c * x - s * y + rel[0]
                pts[:, 1] = s * x + c * y + rel[1]
        return pts


@dataclass
class Relations:
    t1: np.ndarray  # (R,) float64
    t2: np.ndarray  # (R,) float64
    rel: np.ndarray  # (R, 6) x, y, z, roll, pitch, yaw: pose(t2) in the frame of pose(t1)

    def __len__(self) -> int:
        return len(self.t1)


def _floats(path, lineno, tok, what):
    try:
        v = list(map(float, tok))
    except ValueError:
        bad = next(t for t in tok if not is_float(t))
        raise FormatError(path, f"{what}: not a number: {bad!r}", line=lineno) from None
    # One sum instead of a test per value: NaN/inf anywhere make it non-finite.
    if not math.isfinite(sum(v)) and not all(math.isfinite(x) for x in v):
        raise FormatError(path, f"{what}: non-finite value (NaN or inf)", line=lineno)
    return v


def _count(path, lineno, tok, k, what):
    try:
        n = int(tok[k])
    except (IndexError, ValueError):
        raise FormatError(path, f"{what}: reading count missing or not an integer", line=lineno) from None
    if n < 0:
        raise FormatError(path, f"{what}: negative reading count {n}", line=lineno)
    return n


def _default_angles(n: int) -> np.ndarray:
    """FLASER/RLASER carry no angles: CARMEN's own guess (logtools, carmen_laser_guess_fov /
    _angle_increment) for a SICK LMS: start at -90 degrees; 180/181 beams at 1 degree,
    360/361 at 0.5, 400/401 at 0.25 (the 180-, 360- and 400-beam logs drop the last beam);
    any other count spread over 180 degrees end to end."""
    if n <= 1:
        return np.full(n, -math.pi / 2, np.float32)
    inc = {180: 1.0, 181: 1.0, 360: 0.5, 361: 0.5, 400: 0.25, 401: 0.25}.get(n)
    step = math.radians(inc) if inc is not None else math.pi / (n - 1)
    return (-math.pi / 2 + np.arange(n) * step).astype(np.float32)


def read_carmen(path) -> CarmenLog:
    """Read a CARMEN log; FormatError naming file and line for malformed records."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    od_t, od_p, od_v = [], [], []
    la_t, kinds, ranges, angles, lpose, rpose, maxr, lines = [], [], [], [], [], [], [], []
    params = {}
    angle_cache: dict[int, np.ndarray] = {}
    last = 0
    for lineno, line in read_lines(path):
        last = lineno
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        kind = tok[0]
        if kind == "ODOM":
            if len(tok) != 10:
                raise FormatError(path, f"ODOM: expected 10 fields (ODOM x y theta tv rv accel ipc_timestamp "
                                        f"hostname logger_timestamp), found {len(tok)}", line=lineno)
            v = _floats(path, lineno, tok[1:8], "ODOM")
            od_p.append(v[0:3])
            od_v.append(v[3:6])
            od_t.append(v[6])
        elif kind in ("FLASER", "RLASER"):
            n = _count(path, lineno, tok, 1, kind)
            if len(tok) != n + 11:
                raise FormatError(path, f"{kind}: {n} readings need {n + 11} fields, found {len(tok)} "
                                        f"(truncated line?)", line=lineno)
            v = _floats(path, lineno, tok[2:n + 9], kind)
            ranges.append(np.array(v[:n], np.float32))
            if n not in angle_cache:
                angle_cache[n] = _default_angles(n)
            angles.append(angle_cache[n])
            lpose.append(v[n:n + 3])
            rpose.append(v[n + 3:n + 6])
            la_t.append(v[n + 6])
            maxr.append(math.nan)
            kinds.append(kind)
            lines.append(lineno)
        elif kind == "ROBOTLASER1":
            n = _count(path, lineno, tok, 8, kind)
            m = _count(path, lineno, tok, 9 + n, kind) if len(tok) > 9 + n else None
            if m is None or len(tok) != 9 + n + 1 + m + 11 + 3:
                need = "?" if m is None else 9 + n + 1 + m + 14
                raise FormatError(path, f"ROBOTLASER1: expected {need} fields for {n} readings, found {len(tok)} "
                                        f"(truncated line?)", line=lineno)
            head = _floats(path, lineno, tok[1:8], kind)  # laser_type start fov res max_range accuracy remission
            r = _floats(path, lineno, tok[9:9 + n], kind)
            tail = _floats(path, lineno, tok[10 + n + m:10 + n + m + 12], kind)
            start, res = head[1], head[3]
            ranges.append(np.array(r, np.float32))
            angles.append((start + np.arange(n) * res).astype(np.float32))
            lpose.append(tail[0:3])
            rpose.append(tail[3:6])
            la_t.append(tail[11])
            maxr.append(head[4] if head[4] > 0 else math.nan)
            kinds.append(kind)
            lines.append(lineno)
        elif kind == "PARAM" and len(tok) >= 3:
            params[tok[1]] = tok[2]
        # Anything else (SYNC, TRUEPOS, RAWLASER, NMEA, ...) is not needed here.
    if not od_t and not la_t:
        raise FormatError(path, "no ODOM or laser records (empty or not a CARMEN log)", line=last or 1)
    return CarmenLog(
        path=str(path),
        odom_timestamps=np.array(od_t, float), odom_poses=np.array(od_p, float).reshape(-1, 3),
        odom_velocities=np.array(od_v, float).reshape(-1, 3),
        laser_timestamps=np.array(la_t, float), laser_kinds=kinds, ranges=ranges, angles=angles,
        laser_poses=np.array(lpose, float).reshape(-1, 3), robot_poses=np.array(rpose, float).reshape(-1, 3),
        max_ranges=np.array(maxr, float), params=params, lines=np.array(lines, np.int64))


def read_relations(path) -> Relations:
    """Kümmerle et al. relations: `t1 t2 x y z roll pitch yaw` per line, '#' comments."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    rows = []
    last = 0
    for lineno, line in read_lines(path):
        last = lineno
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        if len(tok) != 8:
            raise FormatError(path, f"expected 8 columns (t1 t2 x y z roll pitch yaw), found {len(tok)}",
                              line=lineno)
        rows.append(_floats(path, lineno, tok, "relation"))
    if not rows:
        raise FormatError(path, "no relations (empty file)", line=last or 1)
    a = np.array(rows, float)
    return Relations(a[:, 0], a[:, 1], a[:, 2:8])


def carmen_to_dataset(log: CarmenLog, name: str, kinds=("FLASER", "RLASER", "ROBOTLASER1"),
                      max_range: float | None = None, provenance: dict | None = None):
    """A Dataset with one 2D scan (points z = 0, robot frame) per laser record of the given
    kinds, stamped with the record's own timestamp; the ODOM stream as odometry, and each
    record's own robot pose, in file order, as scan_odometry."""
    from ..dataset import Dataset, Manifest, Scans

    recorded = [i for i, k in enumerate(log.laser_kinds) if k in kinds]
    late = out_of_order_records(log, recorded)
    sel = sorted(recorded, key=lambda i: log.laser_timestamps[i])  # stable: log order for equal stamps
    clouds = [log.points(i, max_range) for i in sel]
    odo = log.odometry() if log.n_odometry else None
    sensors = ["scans"] + (["odometry"] if odo is not None else []) + (["scan_odometry"] if recorded else [])
    man = Manifest(name=name, n_scans=len(sel), crs="local", offset=(0.0, 0.0), sensors=sensors,
                   provenance={"source": log.path, "format": "carmen", **(provenance or {}),
                               **({"out_of_order_records": late} if late["count"] else {})}, scan_kind="2d",
                   extra={"laser_kinds": sorted({log.laser_kinds[i] for i in sel}),
                          "max_range": max_range if max_range is not None else DEFAULT_MAX_RANGE})
    ds = Dataset(man, log.laser_timestamps[sel].astype(np.float64), scans=Scans.from_list(clouds), odometry=odo,
                 scan_odometry=_scan_odometry(log, recorded, sel) if recorded else None)
    ds.validate()
    return ds


def _scan_odometry(log: CarmenLog, recorded, sel) -> Trajectory:
    """The robot pose each laser record carries, in file order, naming its scan in `sel`.

    The recorder wrote that pose with the scan, so it needs no interpolation of the ODOM
    stream at a stamp that may be late or early (ACES pairwise ICP: 0.169 m with these poses
    against 0.217 m from the stream; docs/benchmarks-radish-icp.md)."""
    rec = np.asarray(recorded, np.int64)
    where = np.empty(len(log.laser_timestamps), np.int64)
    where[np.asarray(sel, np.int64)] = np.arange(len(sel))
    poses = np.zeros((len(rec), 6))
    poses[:, [0, 1, 5]] = log.robot_poses[rec]
    return Trajectory(log.laser_timestamps[rec], poses, indices=where[rec], name="scan_odometry",
                      meta={"frame": "odometry", "source": "laser records' robot pose, recording order"})


def out_of_order_records(log: CarmenLog, sel) -> dict:
    """Laser records (of `sel`, file order) stamped earlier than the record before them.

    The dataset stores scans in stamp order, so such a record lands among scans taken at
    another heading (Intel: 631 records, 40-50 deg jumps); its content and its embedded
    odometry belong to its file position, which scan_odometry keeps. Reported so that
    importers can say so."""
    t = log.laser_timestamps[np.asarray(sel, np.int64)] if len(sel) else np.zeros(0)
    late = np.flatnonzero(np.diff(t) < 0) + 1
    first = int(log.lines[sel[late[0]]]) if len(late) and log.lines is not None else None
    return {"count": len(late), "first_line": first}
