"""Point reduction, local surface analysis and per-point classes of a 3D scan.

The classification follows the reduction step of the Virtual 2D Scan method: remove
the ground, vegetation and small objects, keep points on tall vertical planar surfaces
(building walls). Input points are expected *levelled* (z up; compensate roll and
pitch first, see virtual_scan.level_points) in a frame centred at the robot.

1. voxel reduction (one centroid per occupied voxel, the octree-leaf reduction of 3DTK);
2. local PCA over the k nearest voxels: normal, and eigenvalues for planarity;
3. ground: points close to the lowest points around them, on near-horizontal surfaces;
4. wall candidates: non-ground voxels on near-vertical planar patches;
5. walls: candidates whose 2D column holds a vertically continuous run of candidates
   at least `min_wall_run` tall. This drops cars, hedges, fences, porches (too low),
   balcony parapets (stacked 1 m faces with gaps) and tree crowns (short near-vertical
   facets); the gap allowed inside a run grows with range, as the beams spread.
Everything else is CLASS_OTHER.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .classes import CLASS_GROUND, CLASS_OTHER, CLASS_WALL


def voxel_reduce(points, voxel: float):
    """Centroids of the occupied voxels and, per input point, its voxel index.

    Returns (centroids (V, 3) float64, inverse (N,) int64, counts (V,)).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    if voxel <= 0:
        raise ValueError("voxel size must be positive")
    ijk = np.floor(p / voxel).astype(np.int64)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    cent = np.empty((len(counts), 3))
    for k in range(3):
        cent[:, k] = np.bincount(inverse, weights=p[:, k], minlength=len(counts)) / counts
    return cent, inverse, counts


def octree_reduce(points, voxel: float, rng: np.random.Generator | None = None) -> np.ndarray:
    """Indices of one original point per occupied voxel (random if rng, else the first)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, np.int64)
    _, inverse, counts = voxel_reduce(p, voxel)
    order = np.argsort(inverse, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    if rng is None:
        return order[starts]
    return order[starts + (rng.random(len(counts)) * counts).astype(np.int64)]


def sym3_eig(xx, yy, zz, xy, xz, yz):
    """Eigenvalues l1 >= l2 >= l3 and the unit eigenvector of l3 of symmetric 3x3
    matrices given by their six entries (arrays); closed form, much faster than eigh
    for many small matrices."""
    m = (xx + yy + zz) / 3.0
    a, b, c = xx - m, yy - m, zz - m
    p2 = (a * a + b * b + c * c + 2.0 * (xy * xy + xz * xz + yz * yz)) / 6.0
    p = np.sqrt(p2)
    det = a * (b * c - yz * yz) - xy * (xy * c - yz * xz) + xz * (xy * yz - b * xz)
    ok = p2 > 1e-24  # (nearly) isotropic: all eigenvalues equal m
    r = np.clip(det / np.where(ok, 2.0 * p ** 3, 1.0), -1.0, 1.0) * ok
    phi = np.arccos(r) / 3.0
    l1 = m + 2.0 * p * np.cos(phi)
    l3 = m + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    l2 = 3.0 * m - l1 - l3
    # Eigenvector of l3: the largest cross product of two rows of (A - l3 I).
    r0 = np.stack([xx - l3, xy, xz], axis=-1)
    r1 = np.stack([xy, yy - l3, yz], axis=-1)
    r2 = np.stack([xz, yz, zz - l3], axis=-1)
    cands = [np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)]
    norms = np.stack([np.einsum("...i,...i->...", v, v) for v in cands], axis=-1)
    best = np.argmax(norms, axis=-1)
    v = np.choose(best[..., None], cands)
    nv = np.sqrt(np.take_along_axis(norms, best[..., None], axis=-1))
    iso = nv[..., 0] < 1e-30  # isotropic or degenerate: any direction
    v = np.where(iso[..., None], np.array([0.0, 0.0, 1.0]), v / np.maximum(nv, 1e-300))
    return np.stack([l1, l2, l3], axis=-1), v


def local_pca(points, k: int = 8):
    """Per point: unit normal (smallest principal axis) and eigenvalues l1 >= l2 >= l3
    of the covariance of its k nearest neighbours (itself included)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    k = int(min(k, n))
    _, nn = cKDTree(p).query(p, k=k)
    nn = nn.reshape(n, k)
    q = p[nn]  # (n, k, 3)
    q -= q.mean(axis=1, keepdims=True)
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    ev, normal = sym3_eig((x * x).mean(1), (y * y).mean(1), (z * z).mean(1), (x * y).mean(1), (x * z).mean(1),
                          (y * z).mean(1))
    return normal, np.maximum(ev, 0.0)


@dataclass
class ClassifyConfig:
    voxel: float = 0.15  # m, reduction before the local analysis
    k: int = 8  # neighbours for PCA
    ground_cell: float = 1.0  # m, grid of local lowest points
    ground_window: int = 5  # cells: the ground height is the minimum over this window
    ground_tol: float = 0.25  # m above the local ground height
    ground_min_nz: float = 0.7  # |normal z| of a ground surface (up to ~45 deg slope)
    wall_max_nz: float = 0.3  # |normal z| of a vertical surface (within ~17 deg)
    wall_max_thickness: float = 0.06  # m, sqrt(l3): spread across the surface near the sensor
    wall_thickness_per_m: float = 0.01  # m per m of range (sparse far points, motion smear)
    wall_min_elongation: float = 0.08  # l2 / l1: rejects lines (poles, trunk edges)
    wall_cell: float = 0.5  # m, 2D column size for the continuity test
    min_wall_run: float = 3.0  # m of vertically continuous candidates in a column
    min_wall_length: float = 1.5  # m, horizontal extent of a group of tall columns near the sensor
    length_check_range: float = 20.0  # m, where columns are dense enough for that test
    max_wall_base: float = 2.5  # m above ground: lowest point of a wall's run near the sensor
    run_gap: float = 0.6  # m, largest gap inside a run near the sensor
    run_gap_per_m: float = 0.035  # m of gap allowed per metre of range (1 deg beams, x2)
    min_range: float = 0.0  # m, points closer (horizontally) are OTHER (the robot itself)

    def to_json(self) -> dict:
        return asdict(self)


def ground_height(points, cfg: ClassifyConfig) -> np.ndarray:
    """Per point: its height above the local ground (the lowest points around it)."""
    p = np.asarray(points)
    ij = np.floor(p[:, :2] / cfg.ground_cell).astype(np.int64)
    ij -= ij.min(axis=0)
    shape = tuple(ij.max(axis=0) + 1)
    zmin = np.full(shape, np.inf)
    np.minimum.at(zmin, (ij[:, 0], ij[:, 1]), p[:, 2])
    # The ground under a car or a hedge is hidden; its height comes from the neighbours.
    ref = ndimage.minimum_filter(zmin, size=cfg.ground_window, mode="nearest")
    return p[:, 2] - ref[ij[:, 0], ij[:, 1]]


def ground_mask(points, normals, cfg: ClassifyConfig, height=None) -> np.ndarray:
    """Points near the local lowest surface on near-horizontal patches."""
    h = ground_height(points, cfg) if height is None else height
    near = h <= cfg.ground_tol
    flat = np.abs(normals[:, 2]) >= cfg.ground_min_nz
    return near & (flat | (h <= 0.5 * cfg.ground_tol))


def _continuous_runs(cols, z, gap, base):
    """Per point: the height of its run (a sequence of one column's points sorted by z
    with no step larger than the allowed gap) and the lowest `base` value of the run."""
    order = np.lexsort((z, cols))
    c, zz, g = cols[order], z[order], gap[order]
    new = np.ones(len(c), dtype=bool)
    new[1:] = (c[1:] != c[:-1]) | (np.diff(zz) > np.maximum(g[1:], g[:-1]))
    run = np.cumsum(new) - 1
    zlo = np.full(run[-1] + 1, np.inf)
    zhi = np.full(run[-1] + 1, -np.inf)
    blo = np.full(run[-1] + 1, np.inf)
    np.minimum.at(zlo, run, zz)
    np.maximum.at(zhi, run, zz)
    np.minimum.at(blo, run, base[order])
    h, b = np.empty(len(c)), np.empty(len(c))
    h[order] = (zhi - zlo)[run]
    b[order] = blo[run]
    return h, b


def _long_enough(xy, tall, rng_xy, cfg: ClassifyConfig) -> np.ndarray:
    """False for tall columns near the sensor that belong to a narrow object (a tree
    trunk running into its crown, a pole): a wall continues sideways. Far away the
    columns are too sparse to tell, so the test applies within cfg.length_check_range."""
    keep = np.ones(len(xy), dtype=bool)
    near = tall & (rng_xy <= cfg.length_check_range)
    if not near.any():
        return keep
    cell = cfg.wall_cell
    ij = np.floor(xy[near] / cell).astype(np.int64)
    lo = ij.min(axis=0)
    ij -= lo
    occ = np.zeros(tuple(ij.max(axis=0) + 1), dtype=bool)
    occ[ij[:, 0], ij[:, 1]] = True
    # columns up to one empty cell apart belong together
    labels, k = ndimage.label(ndimage.binary_dilation(occ, np.ones((3, 3), bool)), np.ones((3, 3), bool))
    lab = labels[ij[:, 0], ij[:, 1]]
    ext = np.zeros(k + 1)
    for axis in (0, 1):
        mn = np.full(k + 1, np.inf)
        mx = np.full(k + 1, -np.inf)
        np.minimum.at(mn, lab, ij[:, axis])
        np.maximum.at(mx, lab, ij[:, axis])
        ext += ((mx - mn + 1) * cell) ** 2
    ok = np.sqrt(ext) >= cfg.min_wall_length
    idx = np.flatnonzero(near)
    keep[idx] = ok[lab]
    return keep


def classify_reduced(points, cfg: ClassifyConfig | None = None):
    """Classes of already reduced (voxel) points, with their normals; see classify()."""
    cfg = cfg or ClassifyConfig()
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cls = np.full(len(p), CLASS_OTHER, dtype=np.uint8)
    if len(p) < 3:
        return cls, np.zeros((len(p), 3))
    normals, ev = local_pca(p, cfg.k)
    hgt = ground_height(p, cfg)
    ground = ground_mask(p, normals, cfg, hgt)
    cls[ground] = CLASS_GROUND
    l1 = np.maximum(ev[:, 0], 1e-12)
    rng_xy = np.hypot(p[:, 0], p[:, 1])
    cand = (~ground & (np.abs(normals[:, 2]) <= cfg.wall_max_nz)
            & (np.sqrt(np.maximum(ev[:, 2], 0.0)) <= cfg.wall_max_thickness + cfg.wall_thickness_per_m * rng_xy)
            # Far away the k neighbours come from one vertical scan line, so a wall looks
            # linear there too: the test against poles applies near the sensor only.
            & ((ev[:, 1] / l1 >= cfg.wall_min_elongation) | (rng_xy > cfg.length_check_range)))
    if cfg.min_range > 0:
        cand &= rng_xy >= cfg.min_range
    idx = np.flatnonzero(cand)
    if len(idx):
        gap = cfg.run_gap + cfg.run_gap_per_m * rng_xy[idx]
        tall = np.zeros(len(idx), dtype=bool)
        # Two column grids offset by half a cell, so that a wall line on a cell border
        # is not split into two short columns.
        for shift in (0.0, 0.5 * cfg.wall_cell):
            ij = np.floor((p[idx, :2] + shift) / cfg.wall_cell).astype(np.int64)
            ij -= ij.min(axis=0)
            col = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
            run_h, run_base = _continuous_runs(col, p[idx, 2], gap, hgt[idx])
            # near the sensor a wall is seen down to (almost) the ground; a tree crown
            # with near-vertical facets starts metres above it
            tall |= (run_h >= cfg.min_wall_run) & ((run_base <= cfg.max_wall_base)
                                                   | (rng_xy[idx] > cfg.length_check_range))
        tall &= _long_enough(p[idx, :2], tall, rng_xy[idx], cfg)
        cls[idx[tall]] = CLASS_WALL
    return cls, normals


def classify(points, cfg: ClassifyConfig | None = None) -> np.ndarray:
    """One class per point (CLASS_GROUND / CLASS_WALL / CLASS_OTHER) of a levelled scan.

    The analysis runs on voxel centroids; every point takes the class of its voxel.
    """
    cfg = cfg or ClassifyConfig()
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=np.uint8)
    cent, inverse, _ = voxel_reduce(p, cfg.voxel)
    cls, _ = classify_reduced(cent, cfg)
    return cls[inverse]
