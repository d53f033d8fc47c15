"""Scan pairs with a known transform for `refpath register` (bench/bench_register.py, tests).

- `rescan`: a real cloud as another scanner would see it: the nearest point per direction
  bin of a scanner at another pose and with another angular grid (occlusion kept), moved
  along the bin's centre ray onto the cloud's local plane where there is one, with range
  noise. Source and target of a pair are both rescans, so neither shares the other's
  sampling pattern (the difficulty of real consecutive scans).
- `ring_scan`: a 16-ring lidar (2 deg between rings, 0.2 deg along them, like a VLP-16)
  in a synthetic street of boxes on flat ground, ray-cast exactly: the rings' sampling
  (points centimetres apart along a ring, decimetres to metres between rings) is what
  raw-point normals fail on.
- `subsample_pair`: disjoint random halves of one real cloud, one moved, with range noise.
"""

from __future__ import annotations

import numpy as np

from backend.algorithms import geometry as g
from backend.algorithms import icp


def rescan(points: np.ndarray, pose, res_deg: tuple[float, float], rng: np.random.Generator,
           noise: float = 0.01) -> np.ndarray:
    """`points` (real cloud, its own frame) as seen by a scanner at `pose` (6D, same frame) with
    bins of res_deg (azimuth, elevation); returns points in the scanner's frame."""
    nrm = icp.estimate_normals(points, k=20, planarity=0.03)
    planar = icp.has_normal(nrm)
    T = g.pose_to_matrix(pose)
    q = g.transform_points(g.invert(T), points)
    n_loc = nrm @ T[:3, :3]
    r = np.linalg.norm(q, axis=1)
    az = np.arctan2(q[:, 1], q[:, 0])
    el = np.arcsin(np.clip(q[:, 2] / np.maximum(r, 1e-12), -1, 1))
    ra, re_ = np.radians(res_deg)
    ph = rng.uniform(0, 1, 2)  # the grid's phase: another scanner's beams
    ia = np.floor(az / ra + ph[0]).astype(np.int64)
    ie = np.floor(el / re_ + ph[1]).astype(np.int64)
    key = ia * 1_000_003 + ie
    order = np.lexsort((r, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]]
    sel = order[first]  # nearest point per bin: what the beam hits
    a_c, e_c = (ia[sel] + 0.5 - ph[0]) * ra, (ie[sel] + 0.5 - ph[1]) * re_
    u = np.c_[np.cos(e_c) * np.cos(a_c), np.cos(e_c) * np.sin(a_c), np.sin(e_c)]
    p, nn = q[sel], n_loc[sel]
    den = np.einsum("ij,ij->i", u, nn)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("ij,ij->i", p, nn) / np.where(np.abs(den) > 0.2, den, np.nan)
    on_plane = planar[sel] & np.isfinite(t) & (np.abs(t - r[sel]) < 0.5 * max(ra, re_) * r[sel] + 0.02)
    out = np.where(on_plane[:, None], u * t[:, None], p)
    rr = np.linalg.norm(out, axis=1, keepdims=True)
    return out * (1 + rng.normal(0, noise, (len(out), 1)) / rr)


def viewpoint_pair(points: np.ndarray, rng: np.random.Generator, step: float = 1.0,
                   res_deg: tuple[float, float] = (0.2, 2.0), noise: float = 0.01):
    """Two rescans of a real cloud: the target from its own origin, the source from a scanner
    moved by `step` m (random direction, +-5 cm in height) and turned by up to 10 deg.
    Returns (source, target, T) with T mapping source points into the target's frame."""
    d = rng.normal(size=2)
    d = step * d / np.linalg.norm(d)
    pt = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    ps = [d[0], d[1], rng.uniform(-0.05, 0.05), 0.0, 0.0, np.radians(rng.uniform(-10, 10))]
    tgt = rescan(points, pt, res_deg, rng, noise)
    src = rescan(points, ps, res_deg, rng, noise)
    return src, tgt, np.linalg.solve(g.pose_to_matrix(pt), g.pose_to_matrix(ps))


def subsample_pair(points: np.ndarray, rng: np.random.Generator, noise: float = 0.01):
    """Disjoint random halves of a real cloud, the source moved by up to 1 m / 10 deg."""
    T = g.pose_to_matrix([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-0.1, 0.1),
                          np.radians(rng.uniform(-2, 2)), np.radians(rng.uniform(-2, 2)),
                          np.radians(rng.uniform(-10, 10))])
    half = rng.random(len(points)) < 0.5
    s = points[~half]
    s = s * (1 + rng.normal(0, noise, (len(s), 1)) / np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-9))
    return g.transform_points(g.invert(T), s), points[half], T


# (centre x, centre y, width x, depth y, height) of the street's boxes, m
STREET_BOXES = ((-15, 12, 10, 6, 8), (12, 14, 8, 8, 6), (14, -12, 12, 5, 10), (-14, -14, 6, 9, 7),
                (0, 24, 20, 3, 5), (25, 0, 3, 14, 9), (-25, 2, 4, 10, 6), (6, -5, 1.5, 4, 1.5),
                (-6, 5, 4, 1.8, 1.4))


def ring_scan(pose, rng: np.random.Generator, rings: int = 16, fov_deg: tuple[float, float] = (-15.0, 15.0),
              az_res_deg: float = 0.2, noise: float = 0.01, max_range: float = 60.0) -> np.ndarray:
    """A 16-ring lidar scan of the street (flat ground z = 0, STREET_BOXES) from the sensor
    pose `pose` (6D); points in the sensor frame, range noise `noise` m."""
    el = np.radians(np.linspace(fov_deg[0], fov_deg[1], rings))
    az = np.radians(np.arange(0.0, 360.0, az_res_deg) + rng.uniform(0, az_res_deg))
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    T = g.pose_to_matrix(pose)
    o, dw = T[:3, 3], d @ T[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = -o[2] / dw[:, 2]
        t = np.where(tg > 0, tg, np.inf)
        for cx, cy, w, dd, h in STREET_BOXES:  # slab test per box
            lo, hi = np.array([cx - w / 2, cy - dd / 2, 0.0]), np.array([cx + w / 2, cy + dd / 2, h])
            t1, t2 = (lo - o) / dw, (hi - o) / dw
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            t = np.where((tn <= tf) & (tn > 0) & (tn < t), tn, t)
    ok = t < max_range
    return d[ok] * (t[ok] + rng.normal(0, noise, int(ok.sum())))[:, None]


def street_pair(rng: np.random.Generator, noise: float = 0.01):
    """Two ring scans of the street, the source's sensor 0.5-1.5 m ahead, turned up to 5 deg
    and tilted up to 1 deg. Returns (source, target, T source -> target frame)."""
    pt = [0.0, 0.0, 1.8, 0.0, 0.0, 0.0]
    ps = [rng.uniform(0.5, 1.5), rng.uniform(-0.3, 0.3), 1.8 + rng.uniform(-0.02, 0.02),
          np.radians(rng.uniform(-1, 1)), np.radians(rng.uniform(-1, 1)), np.radians(rng.uniform(-5, 5))]
    tgt = ring_scan(pt, rng, noise=noise)
    src = ring_scan(ps, rng, noise=noise)
    return src, tgt, np.linalg.solve(g.pose_to_matrix(pt), g.pose_to_matrix(ps))
