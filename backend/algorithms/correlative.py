"""Correlative scan matching for 2D scans (Olson 2009, "Real-time correlative scan matching").

The model scan is rasterised into a likelihood grid: each cell holds exp(-d^2 / 2 sigma^2),
d the distance from the cell centre to the nearest model point (a Euclidean distance
transform). A candidate pose (x, y, yaw) of the data scan scores the mean likelihood of its
points. The search is brute force over a window around an initial pose:

1. coarse: yaw in steps of `coarse_yaw` deg over +-`win_yaw`, translation in steps of one
   cell of a low-resolution grid (`coarse` fine cells per side) whose value is the maximum of
   the fine cells it covers (Olson's upper bound), over +-`win_xy`;
2. fine: around the best `keep` coarse candidates, at the fine grid's resolution over the
   coarse cell, yaw in steps of `fine_yaw` deg over +-one coarse step.

Every translation of a pass is a whole number of cells, so a yaw's scores for all
translations are one vectorised lookup of the grid at (point cell + offset).
Among the fine candidates that score within `tie` (relative) of the best, the one closest
to the initial pose wins, so that flat directions (a corridor's axis) keep the prior.

Optional motion model (`prior_sigma`, Olson 2009's p(x | u)): every candidate's score is
multiplied by a Gaussian of its distance from the initial pose (the odometry's prediction),
exp(-(dxy^2 / sxy^2 + dyaw^2 / syaw^2) / 2). The score is a mean likelihood, i.e. the scan
counts as one measurement: a product over its ~180 points would make any prior negligible.
With it a correct odometry turn beats a slightly better-scoring match far from it.

Pure computation: no I/O. Scans are 2D (the x, y columns of (N, 3) points; z ignored).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt


@dataclass
class CorrelativeResult:
    x: float
    y: float
    yaw: float  # rad
    score: float  # mean likelihood of the data points at the pose, in [0, 1]
    prior_score: float  # the same at the initial pose

    def matrix(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = self.x, self.y
        return T


class LikelihoodGrid:
    """Likelihood grid of a 2D model scan at resolution `res` (m), smoothed by `sigma` (m)."""

    def __init__(self, points: np.ndarray, res: float = 0.05, sigma: float = 0.1, margin: float = 1.0,
                 coarse: int = 4):
        pts = np.asarray(points, dtype=np.float64)[:, :2]
        if len(pts) == 0:
            raise ValueError("LikelihoodGrid: no model points")
        if res <= 0 or sigma <= 0 or coarse < 1:
            raise ValueError("LikelihoodGrid: res, sigma > 0 and coarse >= 1 expected")
        self.res, self.sigma, self.coarse = float(res), float(sigma), int(coarse)
        lo = pts.min(axis=0) - margin
        shape = np.ceil((pts.max(axis=0) + margin - lo) / res).astype(int) + 1
        shape = ((shape + coarse - 1) // coarse) * coarse  # whole coarse cells
        self.origin = lo
        ij = np.floor((pts - lo) / res).astype(int)
        occ = np.zeros(shape, bool)
        occ[ij[:, 0], ij[:, 1]] = True
        d = distance_transform_edt(~occ) * res
        self.fine = np.exp(-0.5 * (d / sigma) ** 2).astype(np.float32)
        sx, sy = shape // coarse
        self.low = self.fine.reshape(sx, coarse, sy, coarse).max(axis=(1, 3))

    def score(self, pts_xy: np.ndarray) -> float:
        """Mean likelihood of points (model frame)."""
        return float(_lookup(self.fine, self.origin, self.res, np.asarray(pts_xy, float)[None, :, :2], np.zeros((1, 2), int))[0, 0])


def _lookup(grid: np.ndarray, origin: np.ndarray, res: float, pts: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Mean over points of grid[cell(point) + offset] (0 outside): (Y, K) for pts (Y, N, 2), offsets (K, 2).

    The grid is padded with zeros by more than twice the largest offset, cells are clipped
    into the padding, and the lookup is one flat gather.
    """
    k = int(np.abs(offsets).max()) if len(offsets) else 0
    pad = 2 * k + 1
    g = np.pad(grid, pad)
    w = g.shape[1]
    cell = np.floor((pts - origin) / res).astype(np.int64) + pad  # (Y, N, 2)
    cx = np.clip(cell[..., 0], k, g.shape[0] - 1 - k)
    cy = np.clip(cell[..., 1], k, w - 1 - k)
    flat = (cx * w + cy)[:, :, None] + (offsets[:, 0] * w + offsets[:, 1])  # (Y, N, K)
    return g.ravel()[flat].mean(axis=1)


def _rotated(xy: np.ndarray, yaws: np.ndarray, x: float, y: float) -> np.ndarray:
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    px = c * xy[:, 0] - s * xy[:, 1] + x
    py = s * xy[:, 0] + c * xy[:, 1] + y
    return np.stack([px, py], axis=-1)  # (Y, N, 2)


def _xyyaw(p) -> tuple[float, float, float]:
    p = np.asarray(p, dtype=np.float64)
    if p.shape == (4, 4):
        return float(p[0, 3]), float(p[1, 3]), float(np.arctan2(p[1, 0], p[0, 0]))
    return float(p[0]), float(p[1]), float(p[2])


def _offsets(k: int) -> np.ndarray:
    r = np.arange(-k, k + 1)
    return np.stack(np.meshgrid(r, r, indexing="ij"), -1).reshape(-1, 2)


def _prior_weight(sigma, dx, dy, dyaw):
    """Motion-model weight exp(-(d_xy^2 / s_xy^2 + d_yaw^2 / s_yaw^2) / 2); 1 without a prior."""
    if sigma is None:
        return 1.0
    sxy, syaw = sigma
    return np.exp(-0.5 * ((dx * dx + dy * dy) / (sxy * sxy) + dyaw * dyaw / (syaw * syaw)))


def match(grid: LikelihoodGrid, points: np.ndarray, init: np.ndarray, win_xy: float = 0.5,
          win_yaw: float = 30.0, coarse_yaw: float = 1.0, fine_yaw: float = 0.25, keep: int = 3,
          tie: float = 0.01, also: np.ndarray | None = None,
          prior_sigma: tuple[float, float] | None = None) -> CorrelativeResult:
    """Best pose of `points` (data frame, (N, 2|3)) in the grid's model frame near `init`.

    `init`: 4x4 (only x, y and yaw are used) or (x, y, yaw). Windows: +-win_xy m, +-win_yaw deg.
    `also`: a second pose (same forms) the windows are stretched to cover as well (e.g. the
    pose without the odometry's increment, when that increment is doubtful); ties still go
    to the candidate nearest `init`.
    `prior_sigma`: (m, rad) of the motion-model prior around `init` (None = flat prior);
    `score` is then the weighted score and `prior_score` the one at `init` (weight 1).
    """
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    if len(xy) == 0:
        raise ValueError("match: no data points")
    x0, y0, th0 = _xyyaw(init)
    ax, ay, ath = (x0, y0, th0) if also is None else _xyyaw(also)
    dth = float(np.degrees(np.angle(np.exp(1j * (ath - th0)))))
    prior = float(_lookup(grid.fine, grid.origin, grid.res, _rotated(xy, np.array([th0]), x0, y0),
                          np.zeros((1, 2), int))[0, 0])
    # Coarse pass on the max-pooled grid; offsets in coarse cells.
    cres = grid.res * grid.coarse
    yaws = th0 + np.radians(np.arange(min(dth, 0.0) - win_yaw, max(dth, 0.0) + win_yaw + 1e-9, coarse_yaw))
    rx = np.arange(int(np.floor((min(ax - x0, 0.0) - win_xy) / cres)), int(np.ceil((max(ax - x0, 0.0) + win_xy) / cres)) + 1)
    ry = np.arange(int(np.floor((min(ay - y0, 0.0) - win_xy) / cres)), int(np.ceil((max(ay - y0, 0.0) + win_xy) / cres)) + 1)
    off_c = np.stack(np.meshgrid(rx, ry, indexing="ij"), -1).reshape(-1, 2)
    sc = _lookup(grid.low, grid.origin, cres, _rotated(xy, yaws, x0, y0), off_c)  # (Y, K)
    sc = sc * _prior_weight(prior_sigma, off_c[None, :, 0] * cres, off_c[None, :, 1] * cres, (yaws - th0)[:, None])
    # Best first; equal scores (a corridor) nearest the initial pose first, so that the kept
    # candidates do not depend on the sort's tie order (which differs between CPUs' SIMD sorts).
    near = np.hypot(off_c[:, 0], off_c[:, 1])[None, :] * cres + np.abs(yaws - th0)[:, None]
    order = np.lexsort((near.ravel(), -np.round(sc, 9).ravel()))[:max(1, keep)]
    # Fine pass around each kept candidate: the coarse cell (and half a cell around it) at full resolution.
    kf = grid.coarse
    off_f = _offsets(kf)
    cand = []
    for flat in order:
        yi, ki = np.unravel_index(flat, sc.shape)
        cx, cy = x0 + off_c[ki, 0] * cres, y0 + off_c[ki, 1] * cres
        fy = yaws[yi] + np.radians(np.arange(-coarse_yaw, coarse_yaw + 1e-9, fine_yaw))
        sf = _lookup(grid.fine, grid.origin, grid.res, _rotated(xy, fy, cx, cy), off_f)
        sf = sf * _prior_weight(prior_sigma, cx - x0 + off_f[None, :, 0] * grid.res,
                                cy - y0 + off_f[None, :, 1] * grid.res, (fy - th0)[:, None])
        cand.append((sf, fy, cx, cy))
    best = max(float(c[0].max()) for c in cand)
    # Ties (within `tie` of the best): the candidate nearest the initial pose (m + rad at 1 m).
    pick, pick_d = None, np.inf
    for sf, fy, cx, cy in cand:
        yi, ki = np.nonzero(sf >= (1 - tie) * best)
        if len(yi) == 0:
            continue
        px = cx + off_f[ki, 0] * grid.res
        py = cy + off_f[ki, 1] * grid.res
        d = np.hypot(px - x0, py - y0) + np.abs(fy[yi] - th0)
        j = int(np.argmin(d))
        if d[j] < pick_d:
            pick_d = d[j]
            pick = (px[j], py[j], fy[yi[j]], float(sf[yi[j], ki[j]]))
    x, y, th, s = pick
    return CorrelativeResult(float(x), float(y), float(np.angle(np.exp(1j * th))), s, prior)
