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
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from .classes import CLASS_WALL
from .geometry import rot_from_euler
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
    classify: ClassifyConfig = field(default_factory=ClassifyConfig)

    def to_json(self) -> dict:
        return asdict(self)


def level_points(points, roll: float, pitch: float) -> np.ndarray:
    """Points of a robot frame with attitude (roll, pitch) in the levelled frame (same yaw)."""
    R = rot_from_euler(roll, pitch, 0.0)  # R = Ry(pitch) Rx(roll): robot -> levelled
    return np.asarray(points, dtype=np.float64) @ R.T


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
                          wall_points: tuple[float, int] | None = None) -> VirtualScans:
    """Virtual scans of every scan of a `Scans` collection.

    attitudes: (n, 2) roll, pitch per scan (the gyro attitude at the scan times).
    wall_points: (cell, cap) to keep a wall_sample of every scan too (one classification
    serves both); the virtual scans are the same either way.
    """
    cfg = cfg or VirtualScanConfig()
    att = np.asarray(attitudes, dtype=np.float64).reshape(-1, 2)
    if len(att) != len(scans):
        raise ValueError(f"virtual scans: {len(att)} attitudes for {len(scans)} scans")
    t0 = time.perf_counter()
    out, counts = [], np.zeros(len(scans), dtype=np.int64)
    walls = [] if wall_points is not None else None
    for i in range(len(scans)):
        cls = scans.classes_of(i) if cfg.use_true_classes else None
        w = levelled_wall_points(scans[i], att[i, 0], att[i, 1], cfg, classes=cls)
        vs, counts[i] = _project(w, cfg, i)
        out.append(vs)
        if walls is not None:
            walls.append(wall_sample(w, wall_points[0], wall_points[1], cfg.seed, i))
        if progress is not None:
            progress(1)
    return VirtualScans(out, counts, time.perf_counter() - t0, cfg.to_json(), walls)
