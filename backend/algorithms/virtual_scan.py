"""Virtual 2D scans: the wall points of a 3D scan, levelled and projected onto the plane.

Steps per scan (the paper's Section III-A):
1. level: undo roll and pitch (from the gyro attitude at the scan time), so that walls
   are vertical and the projection is a parallel projection along the true vertical;
2. classify the points (pointcloud.classify) and keep the walls;
3. project onto the horizontal plane (drop z);
4. thin to one point per `thin_cell` of the projection (walls hit at close range would
   otherwise hold most of the points), then randomly downsample to `n_points` (the
   paper: fewer than 100 points suffice). Seeded per scan, so a scan's virtual scan
   does not depend on which other scans were extracted.

Before step 1, where the run knows its rotating unit's line sweep (LineSweep), each point is
turned back to where its beam really was (unsweep_points): a line's beams are measured one
after the other while the unit and the robot turn on, but the scan was assembled as if the
whole line had been measured at its first beam.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from .classes import CLASS_WALL
from .geometry import invert, pose_to_matrix, rot_from_euler
from .pointcloud import ClassifyConfig, classify


@dataclass
class VirtualScanConfig:
    n_points: int = 100  # after random downsampling; 0 keeps all
    thin_cell: float = 0.2  # m, one point per cell of the projection before downsampling; 0: off
    min_height: float | None = None  # m above the robot frame origin; None: no limit
    max_height: float | None = None
    max_range: float | None = None  # m horizontally; None: no limit
    use_true_classes: bool = False  # simulated data: take the stored classes (an upper bound)
    seed: int = 0
    # take the rotating unit's line sweep out of the points where the run knows it
    # (extract_virtual_scans' sweep); False: the points as they were assembled
    compensate_sweep: bool = True
    classify: ClassifyConfig = field(default_factory=ClassifyConfig)

    def to_json(self) -> dict:
        return asdict(self)


def level_points(points, roll: float, pitch: float) -> np.ndarray:
    """Points of a robot frame with attitude (roll, pitch) in the levelled frame (same yaw)."""
    R = rot_from_euler(roll, pitch, 0.0)  # R = Ry(pitch) Rx(roll): robot -> levelled
    return np.asarray(points, dtype=np.float64) @ R.T


@dataclass(frozen=True)
class LineSweep:
    """A rotating unit whose lines are not instants. A line's beam at elevation e is measured
    sweep x (e - first_beam) / line_field seconds after the line's instant (the instant its
    drive angle is read: the first beam), while the unit turns on at drive_rate about its
    axis (the unit frame's z) and the robot about its own vertical.

    The line instants of a scan, `lines` of them, are spread evenly over `period` from the
    scan's reference time; line j looks along azimuth j x drive_rate x period / lines in the
    unit's frame, modulo the unit's turn per scan. That is the ScanDriveDuo's layout: its two
    scanners measure back to back at the same instants, the drive turns half a turn per scan."""

    sweep: float  # s, a line's first beam to its last
    drive_rate: float  # rad/s, counter-clockwise about the unit's axis (not 0: it finds the lines)
    period: float  # s, one scan
    lines: int  # line instants per scan
    first_beam: float = -0.5 * np.pi  # rad, elevation of a line's first beam
    line_field: float = np.pi  # rad, elevation from a line's first beam to its last
    mount: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the unit in the robot frame: x, y, z m, rpy rad

    def __post_init__(self):
        if not (np.isfinite(self.sweep) and self.sweep >= 0):
            raise ValueError(f"line sweep: sweep {self.sweep} s must be >= 0")
        if not (np.isfinite(self.drive_rate) and self.drive_rate != 0):
            raise ValueError(f"line sweep: drive_rate {self.drive_rate} rad/s must be finite and not 0")
        if not (np.isfinite(self.period) and self.period > 0 and self.lines >= 1 and self.line_field > 0):
            raise ValueError(f"line sweep: period {self.period} s, lines {self.lines}, line_field "
                             f"{self.line_field} rad must be positive")
        if len(self.mount) != 6:
            raise ValueError(f"line sweep: mount {self.mount!r}: expected x, y, z, roll, pitch, yaw")

    def line_times(self) -> np.ndarray:
        """(lines,) s after the scan's reference time of each line instant."""
        return np.arange(self.lines) * (self.period / self.lines)

    def to_json(self) -> dict:
        return {**asdict(self), "mount": list(self.mount)}


def unsweep_points(points, sweep: LineSweep, line_poses, turn_rate: float = 0.0) -> np.ndarray:
    """(K, 3) float64: points as assembled (robot frame at the scan's reference time, each line
    placed as if measured at its instant) moved to where their beams really were.

    line_poses (lines, 4, 4): the robot frame at each line instant (LineSweep.line_times) in
    the reference frame, the motion the assembly compensated with. turn_rate: rad/s the robot
    turns during the scan. A point's line is the one whose drive angle its azimuth about the
    unit's axis is, seen from that line's frame (_line_of). Its elevation in that frame gives
    its beam's delay; over it the unit turned the beam on about its axis, and the robot turned
    about its own vertical."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    L = np.asarray(line_poses, np.float64)
    if L.shape != (sweep.lines, 4, 4):
        raise ValueError(f"unsweep: line_poses of shape {L.shape}, expected {(sweep.lines, 4, 4)}")
    if len(p) == 0 or sweep.sweep == 0:
        return p.copy()
    M = pose_to_matrix(np.asarray(sweep.mount, np.float64))
    Ui = invert(L @ M)  # the reference frame in the unit's frame at each line instant
    j = _line_of(p, Ui, sweep)
    s = _apply(Ui, j, p)
    el = np.arctan2(s[:, 2], np.hypot(s[:, 0], s[:, 1]))
    delay = sweep.sweep * np.clip((el - sweep.first_beam) / sweep.line_field, 0.0, 1.0)
    s = _turn_z(s, sweep.drive_rate * delay)  # the unit turned on about its axis meanwhile
    q = _turn_z(s @ M[:3, :3].T + M[:3, 3], float(turn_rate) * delay)  # and the robot about its vertical
    return _apply(L, j, q)


def _apply(T: np.ndarray, j: np.ndarray, p: np.ndarray, rows: int = 3) -> np.ndarray:
    """(..., rows) T[j] applied to points p (..., 3), j broadcasting against p's leading shape;
    written out per component (no (K, 3, 3) gather)."""
    return np.stack([T[j, i, 0] * p[..., 0] + T[j, i, 1] * p[..., 1] + T[j, i, 2] * p[..., 2] + T[j, i, 3]
                     for i in range(rows)], axis=-1)


def _line_of(p: np.ndarray, Ui: np.ndarray, sweep: LineSweep) -> np.ndarray:
    """(K,) the line instant each point was measured at: the one in whose unit frame its azimuth
    is that line's drive angle. A point lies on its own line's plane (offset 0) and, where the
    planes of one scan overlap (the robot turned with the drive, or drove past a near point),
    near another line's too, generally not on it: the smaller offset wins. Iterated from the
    first and from the last line's frame; a point still off by more than half a line step
    (near the robot, whose motion shifts its azimuth from line to line nearly as fast as the
    drive) is matched against every line."""
    turn = abs(sweep.drive_rate) * sweep.period  # the drive's turn per scan: the lines' azimuths span it
    step = turn / sweep.lines

    def offset(k, q):  # azimuth in line k's unit frame minus line k's drive angle, wrapped to +-turn/2
        s = _apply(Ui, k, q, rows=2)
        a = np.sign(sweep.drive_rate) * np.arctan2(s[..., 1], s[..., 0]) - k * step
        return np.mod(a + 0.5 * turn, turn) - 0.5 * turn

    best, best_off = np.zeros(len(p), np.int64), np.full(len(p), np.inf)
    for first in (0, sweep.lines - 1):
        j = np.full(len(p), first, np.int64)
        for _ in range(3):
            j = (j + np.rint(offset(j, p) / step).astype(np.int64)) % sweep.lines
        o = np.abs(offset(j, p))
        better = o < best_off
        best[better], best_off[better] = j[better], o[better]
    j = best
    off = np.flatnonzero(best_off > 0.5 * step)
    k = np.arange(sweep.lines)
    for c in range(0, len(off), 2048):  # every line's offset, (lines, chunk): the smallest is the line
        idx = off[c:c + 2048]
        j[idx] = np.argmin(np.abs(offset(k[:, None], p[None, idx])), axis=0)
    return j


def _turn_z(v: np.ndarray, a) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])


def thin_2d(xy, cell: float, rng: np.random.Generator) -> np.ndarray:
    """Indices of one random point per occupied square cell."""
    if len(xy) == 0 or cell <= 0:
        return np.arange(len(xy))
    ij = np.floor(xy / cell).astype(np.int64)
    ij -= ij.min(axis=0)
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    order = rng.permutation(len(key))  # random representative per cell
    _, first = np.unique(key[order], return_index=True)
    return np.sort(order[first])


def levelled_wall_points(points, roll: float, pitch: float, cfg: VirtualScanConfig | None = None,
                         classes=None) -> np.ndarray:
    """(K, 3) wall points of one 3D scan in the levelled robot frame (steps 1-2 and the
    height and range limits), before projection: the virtual scan is their x, y; the
    heights serve the map registration, which estimates the levelling error from them."""
    cfg = cfg or VirtualScanConfig()
    p = level_points(points, roll, pitch)
    if cfg.use_true_classes:
        if classes is None:
            raise ValueError("virtual scan: use_true_classes needs the stored point classes")
        wall = np.asarray(classes) == CLASS_WALL
    else:
        wall = classify(p, cfg.classify) == CLASS_WALL
    w = p[wall]
    if cfg.min_height is not None:
        w = w[w[:, 2] >= cfg.min_height]
    if cfg.max_height is not None:
        w = w[w[:, 2] <= cfg.max_height]
    if cfg.max_range is not None:
        w = w[np.hypot(w[:, 0], w[:, 1]) <= cfg.max_range]
    return w


def thin_3d(points, cell: float, rng: np.random.Generator) -> np.ndarray:
    """Indices of one random point per occupied cubic cell."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0 or cell <= 0:
        return np.arange(len(p))
    ijk = np.floor(p / cell).astype(np.int64)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = rng.permutation(len(key))
    _, first = np.unique(key[order], return_index=True)
    return np.sort(order[first])


def wall_sample(walls, cell: float = 0.2, cap: int = 1500, seed: int = 0, index: int = 0) -> np.ndarray:
    """(K, 3) float32 of levelled wall points: one per `cell` voxel, at most `cap` (random).

    What the map registration (map_registration) refines a pose with: more points than the
    virtual scan, spread over the walls' heights so that the levelling error shows."""
    w = np.asarray(walls, dtype=np.float64).reshape(-1, 3)
    rng = np.random.default_rng([int(seed), int(index), 3])
    w = w[thin_3d(w, cell, rng)]
    if cap and len(w) > cap:
        w = w[np.sort(rng.choice(len(w), cap, replace=False))]
    return w.astype(np.float32)


def virtual_scan(points, roll: float, pitch: float, cfg: VirtualScanConfig | None = None, classes=None,
                 index: int = 0):
    """(K, 2) float32 virtual 2D scan of one 3D scan, and the number of wall points found.

    classes: the stored per-point classes, used only with cfg.use_true_classes.
    index: the scan index, which (with cfg.seed) seeds the downsampling.
    """
    return _project(levelled_wall_points(points, roll, pitch, cfg, classes), cfg or VirtualScanConfig(), index)


def _project(w: np.ndarray, cfg: VirtualScanConfig, index: int):
    """Steps 3-4: the virtual scan and the wall-point count of levelled wall points."""
    xy = w[:, :2]
    n_wall = len(xy)
    rng = np.random.default_rng([int(cfg.seed), int(index)])
    xy = xy[thin_2d(xy, cfg.thin_cell, rng)]
    if cfg.n_points and len(xy) > cfg.n_points:
        xy = xy[np.sort(rng.choice(len(xy), cfg.n_points, replace=False))]
    return xy.astype(np.float32), n_wall


@dataclass
class VirtualScans:
    scans: list[np.ndarray]  # per scan (K_i, 2) float32, robot frame levelled
    n_wall_points: np.ndarray  # (n,) wall points before thinning and downsampling
    seconds: float = 0.0
    config: dict = field(default_factory=dict)
    wall_points: list[np.ndarray] | None = None  # per scan (K_i, 3) wall_sample, when asked for
    line_sweep: dict | None = None  # the LineSweep taken out of the points (to_json); None: as assembled

    def __len__(self) -> int:
        return len(self.scans)

    def concatenated(self):
        """(points (P, 2) float32, offsets (n + 1,) int64) for storing."""
        counts = np.array([len(s) for s in self.scans], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        pts = np.concatenate(self.scans) if self.scans else np.zeros((0, 2), np.float32)
        return pts.astype(np.float32).reshape(-1, 2), offsets


def extract_virtual_scans(scans, attitudes, cfg: VirtualScanConfig | None = None,
                          progress: Callable[[int], None] | None = None,
                          wall_points: tuple[float, int] | None = None, sweep: LineSweep | None = None,
                          line_poses=None, turn_rates=None) -> VirtualScans:
    """Virtual scans of every scan of a `Scans` collection.

    attitudes: (n, 2) roll, pitch per scan (the gyro attitude at the scan times).
    wall_points: (cell, cap) to keep a wall_sample of every scan too (one classification
    serves both); the virtual scans are the same either way.
    sweep: the unit's line sweep, taken out of every scan's points first (unsweep_points)
    unless cfg.compensate_sweep is off or the sweep is 0; then line_poses (n, lines, 4, 4)
    is each scan's motion at its line instants and turn_rates (n,) the robot's, rad/s.
    """
    cfg = cfg or VirtualScanConfig()
    att = np.asarray(attitudes, dtype=np.float64).reshape(-1, 2)
    if len(att) != len(scans):
        raise ValueError(f"virtual scans: {len(att)} attitudes for {len(scans)} scans")
    if not (cfg.compensate_sweep and sweep is not None and sweep.sweep > 0):
        sweep = None
    if sweep is not None:
        line_poses = np.asarray(line_poses, np.float64)
        turn_rates = np.zeros(len(scans)) if turn_rates is None else np.asarray(turn_rates, np.float64).reshape(-1)
        if len(line_poses) != len(scans) or len(turn_rates) != len(scans):
            raise ValueError(f"virtual scans: {len(line_poses)} line motions, {len(turn_rates)} turn rates "
                             f"for {len(scans)} scans")
    t0 = time.perf_counter()
    out, counts = [], np.zeros(len(scans), dtype=np.int64)
    walls = [] if wall_points is not None else None
    for i in range(len(scans)):
        cls = scans.classes_of(i) if cfg.use_true_classes else None
        pts = scans[i] if sweep is None else unsweep_points(scans[i], sweep, line_poses[i], turn_rates[i])
        w = levelled_wall_points(pts, att[i, 0], att[i, 1], cfg, classes=cls)
        vs, counts[i] = _project(w, cfg, i)
        out.append(vs)
        if walls is not None:
            walls.append(wall_sample(w, wall_points[0], wall_points[1], cfg.seed, i))
        if progress is not None:
            progress(1)
    return VirtualScans(out, counts, time.perf_counter() - t0, cfg.to_json(), walls,
                        None if sweep is None else sweep.to_json())
