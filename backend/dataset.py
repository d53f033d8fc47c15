"""In-memory form of a dataset: the recording of one robot run plus its reference map.

No I/O here: `store.py` reads and writes it, `formats/` and `hardware/` make it.
Units are metres, radians and seconds; points are in the robot frame at the scan's
reference time; streams and the map are in the map frame (projected CRS minus offset).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Per-point classes, kept with the algorithms that use them and re-exported here.
from .algorithms.classes import CLASS_GROUND, CLASS_NAMES, CLASS_OTHER, CLASS_UNKNOWN, CLASS_WALL  # noqa: F401
from .algorithms.metrics import StartPose
from .algorithms.trajectory import Trajectory
from .errors import DatasetError

FORMAT_VERSION = 1

# Germany: Gauss-Krüger zone 3 with the paper's offset.
PAPER_CRS = "EPSG:31467"
PAPER_OFFSET = (3548500.0, 5806400.0)


@dataclass
class Manifest:
    name: str
    n_scans: int
    crs: str = PAPER_CRS
    offset: tuple[float, float] = PAPER_OFFSET  # easting, northing subtracted from the CRS
    sensors: list[str] = field(default_factory=list)  # which of the Dataset's parts exist
    provenance: dict = field(default_factory=dict)  # source, seed, command, created, ...
    simulated: bool = False
    scan_kind: str = "3d"  # "3d" or "2d" (2D laser logs: points with z = 0)
    format_version: int = FORMAT_VERSION
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "name": self.name, "n_scans": int(self.n_scans), "crs": self.crs,
            "offset": [float(self.offset[0]), float(self.offset[1])], "sensors": list(self.sensors),
            "provenance": self.provenance, "simulated": bool(self.simulated), "scan_kind": self.scan_kind,
            "format_version": int(self.format_version), "extra": self.extra,
        }

    @classmethod
    def from_json(cls, d: dict, source: str = "manifest.json") -> Manifest:
        try:
            return cls(name=str(d["name"]), n_scans=int(d["n_scans"]), crs=str(d.get("crs", PAPER_CRS)),
                       offset=tuple(float(v) for v in d.get("offset", PAPER_OFFSET)),
                       sensors=list(d.get("sensors", [])), provenance=dict(d.get("provenance", {})),
                       simulated=bool(d.get("simulated", False)), scan_kind=str(d.get("scan_kind", "3d")),
                       format_version=int(d.get("format_version", FORMAT_VERSION)), extra=dict(d.get("extra", {})))
        except KeyError as e:
            raise DatasetError(f"{source}: missing field {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{source}: bad field value: {e}") from None

    def start_pose(self, timestamps=None) -> StartPose | None:
        """The known start pose at scan 1 (`extra.start_pose`: 6 values, or 3 = x, y, yaw), or None.

        `timestamps`: the scans' stamps, for association by time. Known independently of the
        reference path: the simulator writes its true start, a user the surveyed one."""
        sp = self.extra.get("start_pose")
        if sp is None:
            return None
        try:
            pose = tuple(float(v) for v in sp)
            source = self.extra.get("start_pose_source") or ("simulation" if self.simulated else "dataset")
            ts = float(timestamps[0]) if timestamps is not None and len(timestamps) else None
            return StartPose(pose, 0, ts, f"dataset start pose ({source})")
        except (TypeError, ValueError) as e:
            raise DatasetError(f"manifest of {self.name!r}: field 'extra.start_pose': {e}") from None


@dataclass
class Scans:
    """All scans' points concatenated; scan i is points[offsets[i]:offsets[i+1]]."""

    points: np.ndarray  # (M, 3) float32
    offsets: np.ndarray  # (n_scans + 1,) int64
    classes: np.ndarray | None = None  # (M,) uint8, CLASS_*
    intensity: np.ndarray | None = None  # (M,) float32

    @classmethod
    def from_list(cls, clouds, classes=None, intensity=None) -> Scans:
        counts = np.array([len(c) for c in clouds], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        def cat(parts, dtype, shape):
            return np.concatenate(parts).astype(dtype) if len(parts) else np.zeros(shape, dtype)

        pts = cat(clouds, np.float32, (0, 3))
        cls_ = cat(classes, np.uint8, (0,)) if classes is not None else None
        inten = cat(intensity, np.float32, (0,)) if intensity is not None else None
        return cls(pts, offsets, cls_, inten)

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> np.ndarray:
        return self.points[self.offsets[i]: self.offsets[i + 1]]

    def classes_of(self, i: int) -> np.ndarray | None:
        return None if self.classes is None else self.classes[self.offsets[i]: self.offsets[i + 1]]

    def intensity_of(self, i: int) -> np.ndarray | None:
        return None if self.intensity is None else self.intensity[self.offsets[i]: self.offsets[i + 1]]


@dataclass
class GpsFixes:
    timestamps: np.ndarray  # (K,) float64
    xy: np.ndarray  # (K, 2) float64, map frame
    latlon: np.ndarray  # (K, 2) float64 degrees (WGS84)
    altitude: np.ndarray  # (K,) float64 metres
    quality: np.ndarray  # (K,) int8: 0 no fix, 1 GPS, 2 DGPS (NMEA GGA fix quality)
    hdop: np.ndarray  # (K,) float64


@dataclass
class Imu:
    timestamps: np.ndarray  # (K,) float64
    angular_velocity: np.ndarray  # (K, 3) float64 rad/s, robot frame


@dataclass
class ReferenceMap:
    """Wall line segments (x1, y1, x2, y2) in the map frame, each with its building."""

    segments: np.ndarray  # (S, 4) float64
    building_ids: np.ndarray  # (S,) int32
    building_heights: np.ndarray | None = None  # (B,) float64, indexed by building id, if known

    @property
    def n_buildings(self) -> int:
        return len(np.unique(self.building_ids))


@dataclass
class Dataset:
    manifest: Manifest
    scan_timestamps: np.ndarray  # (n_scans,) float64
    scans: Scans | None = None
    odometry: Trajectory | None = None  # wheel odometry stream, odometry frame
    odometry_gyro: Trajectory | None = None  # wheels for distance, gyro for attitude
    imu: Imu | None = None
    gps: GpsFixes | None = None
    map: ReferenceMap | None = None
    truth: Trajectory | None = None  # simulated data only: true 6D pose at each scan time
    # The recorder's own odometry pose of each scan (CARMEN's FLASER robot pose), in recording
    # order: `indices` names each pose's scan. Logs whose stamps go back in recording order
    # (Intel) are processed in this order, as the scans were taken.
    scan_odometry: Trajectory | None = None

    PARTS = ("scans", "odometry", "odometry_gyro", "imu", "gps", "map", "truth", "scan_odometry")

    def present_parts(self) -> list[str]:
        return [p for p in self.PARTS if getattr(self, p) is not None]

    def start_pose(self) -> StartPose | None:
        """The known start pose: the manifest's, else (simulated data) the truth of scan 1, else None."""
        sp = self.manifest.start_pose(self.scan_timestamps)
        if sp is None and self.truth is not None and len(self.truth):
            idx = self.truth.indices
            if idx is None or idx[0] == 0:
                sp = StartPose(tuple(self.truth.poses[0]), 0, float(self.truth.timestamps[0]), "truth of scan 1")
        return sp

    def validate(self) -> None:
        """Check shapes, dtypes and finiteness; raise DatasetError naming the field."""
        n = self.manifest.n_scans
        self.manifest.start_pose()  # a malformed start pose names its field
        _check(self.scan_timestamps, "scan_timestamps", (n,))
        if n > 1 and np.any(np.diff(self.scan_timestamps) < 0):
            raise DatasetError("scan_timestamps: not sorted in time")
        if self.scans is not None:
            s = self.scans
            _check(s.offsets, "scans.offsets", (n + 1,), kind="i")
            if s.offsets[0] != 0 or np.any(np.diff(s.offsets) < 0):
                raise DatasetError("scans.offsets: must start at 0 and never decrease")
            m = int(s.offsets[-1])
            _check(s.points, "scans.points", (m, 3), dtype=np.float32)
            if s.classes is not None:
                _check(s.classes, "scans.classes", (m,), dtype=np.uint8)
            if s.intensity is not None:
                _check(s.intensity, "scans.intensity", (m,), dtype=np.float32)
        for name in ("odometry", "odometry_gyro", "truth", "scan_odometry"):
            t = getattr(self, name)
            if t is not None:
                _check(t.timestamps, f"{name}.timestamps", (len(t),))
                _check(t.poses, f"{name}.poses", (len(t), 6))
        if self.truth is not None and len(self.truth) != n:
            raise DatasetError(f"truth: {len(self.truth)} poses for {n} scans")
        rec = self.scan_odometry
        if rec is not None and (rec.indices is None or not np.array_equal(np.sort(rec.indices), np.arange(n))):
            raise DatasetError(f"scan_odometry.indices: must name each of the {n} scans once")
        if self.imu is not None:
            k = len(self.imu.timestamps)
            _check(self.imu.angular_velocity, "imu.angular_velocity", (k, 3))
        if self.gps is not None:
            g = self.gps
            k = len(g.timestamps)
            _check(g.timestamps, "gps.timestamps", (k,))
            _check(g.xy, "gps.xy", (k, 2), finite=False)  # NaN where there is no fix
            _check(g.latlon, "gps.latlon", (k, 2), finite=False)
            _check(g.altitude, "gps.altitude", (k,), finite=False)
            _check(g.quality, "gps.quality", (k,), kind="i")
            _check(g.hdop, "gps.hdop", (k,), finite=False)
        if self.map is not None:
            s = len(self.map.segments)
            _check(self.map.segments, "map.segments", (s, 4))
            _check(self.map.building_ids, "map.building_ids", (s,), kind="i")


def _check(a, name, shape, dtype=None, kind="f", finite=True):
    if not isinstance(a, np.ndarray):
        raise DatasetError(f"{name}: expected an array, got {type(a).__name__}")
    if a.shape != tuple(shape):
        raise DatasetError(f"{name}: shape {a.shape}, expected {tuple(shape)}")
    if dtype is not None and a.dtype != dtype:
        raise DatasetError(f"{name}: dtype {a.dtype}, expected {np.dtype(dtype)}")
    if dtype is None and a.dtype.kind not in (kind + ("u" if kind == "i" else "")):
        raise DatasetError(f"{name}: dtype {a.dtype}, expected {'integer' if kind == 'i' else 'floating'} values")
    if finite and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero((~np.isfinite(a.reshape(len(a), -1))).any(axis=1))[0]) if a.ndim else 0
        raise DatasetError(f"{name}: non-finite value (first at row {bad})")
