"""Lu/Milios-style 6D graph relaxation (LUM) after Borrmann et al. 2008.

Nodes are the scan poses, edges the pairs of scans that overlap. Per iteration:
1. for every edge (j, k) the closest points between the two scans at the current poses
   (in parallel threads; cKDTree releases the GIL);
2. from those pairs, a linearised pose difference D̄_jk and its covariance C_jk
   (Borrmann et al. Eq. 6-8): with a small global-frame motion delta = (t, w) of a pose,
   a point p moves to p + t + w x (p - c), i.e. p + M(p) delta with M = [I | -[p - c]x].
   For the pairs (a_i of scan j, b_i of scan k) the linear model Z_i = b_i - a_i
   = M_i (delta_j - delta_k) gives D̄ = (M^T M)^-1 M^T Z and C = s^2 (M^T M)^-1;
3. the error function W = sum (D_jk - D̄_jk)^T C_jk^-1 (D_jk - D̄_jk), D_jk = delta_j -
   delta_k (Eq. 2-3 of the paper), with one pose fixed, is minimised by one sparse
   linear system of 6(n-1) unknowns (sparse Cholesky when scikit-sparse is present,
   else scipy's sparse LU of the same SPD matrix; never a dense solve);
4. the small motions are applied to the poses; repeat until the largest change falls
   below `tol` or `max_iter` is reached.

The centre c is the mean of all poses' positions: a linearisation about a point near
the graph keeps the rotation/translation coupling of the system well conditioned.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from .icp import _rodrigues


@dataclass
class EdgeEstimate:
    """The linearised constraint of one edge: D̄ (6,), information C^-1 (6, 6), pairs."""

    j: int
    k: int
    dbar: np.ndarray
    info: np.ndarray
    pairs: int
    rmse: float


@dataclass
class LumResult:
    poses: np.ndarray  # (n, 4, 4) relaxed poses
    iterations: int
    converged: bool
    changes: list = field(default_factory=list)  # per iteration: largest |delta| (m + rad)
    edges_used: int = 0
    edges_dropped: int = 0
    solve_seconds: float = 0.0  # time in the sparse factorisation/solve
    corr_seconds: float = 0.0  # time in the closest-point search
    last_estimates: list = field(default_factory=list)  # EdgeEstimate of the final iteration


def _skew(v: np.ndarray) -> np.ndarray:
    """(n, 3) vectors -> (n, 3, 3) cross-product matrices."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def _point_system(m: np.ndarray, Z: np.ndarray):
    """(n, M^T M, M^T Z) of the point-to-point model Z_i = M_i D, M_i = [I | -[m_i]x], in closed form."""
    n = len(m)
    # M^T M = [[n I, -[sum m]x], [[sum m]x, sum(|m|^2 I - m m^T)]]
    sm = m.sum(axis=0)
    S = _skew(sm[None])[0]
    mm = m.T @ m
    A = np.zeros((6, 6))
    A[:3, :3] = n * np.eye(3)
    A[:3, 3:] = -S
    A[3:, :3] = S
    A[3:, 3:] = np.trace(mm) * np.eye(3) - mm
    # M^T Z = [sum Z, sum m x Z]  ((-[m]x)^T Z = [m]x Z = m x Z)
    g = np.concatenate([Z.sum(axis=0), np.cross(m, Z).sum(axis=0)])
    return n, A, g


def edge_estimate(a: np.ndarray, b: np.ndarray, centre: np.ndarray, min_sigma: float = 1e-3):
    """D̄, information matrix C^-1 and rmse from paired global points a (scan j), b (scan k).

    Accumulates M^T M and M^T Z in closed form (no (3m, 6) matrix is formed).
    """
    m = 0.5 * (a + b) - centre  # linearise about the pair's midpoint
    Z = b - a
    n, A, g = _point_system(m, Z)
    dbar = np.linalg.solve(A, g)
    # residual sum of squares |Z - M dbar|^2, with M dbar = t + w x m
    r = Z - (dbar[:3] + np.cross(dbar[3:], m))
    ss = float(np.einsum("ij,ij->", r, r))
    dof = max(3 * n - 6, 1)
    s2 = max(ss / dof, min_sigma ** 2)
    return dbar, A / s2, float(np.sqrt(np.mean(np.einsum("ij,ij->i", Z, Z))))


def _factor_solve(G: sp.csc_matrix, B: np.ndarray) -> np.ndarray:
    try:  # sparse Cholesky when scikit-sparse (CHOLMOD) is installed
        from sksparse.cholmod import cholesky  # type: ignore

        return cholesky(G)(B)
    except ImportError:
        return spla.splu(G, permc_spec="MMD_AT_PLUS_A").solve(B)


def solve_graph(n: int, estimates: Sequence[EdgeEstimate], fixed: int = 0,
                prior_info: float = 0.0) -> tuple[np.ndarray, sp.csc_matrix]:
    """Minimise W over the small motions delta (n, 6) of all poses, `fixed` held at 0.

    `prior_info` > 0 adds a weak pull of every delta towards 0 (keeps a graph with an
    unconstrained direction solvable); 0 is the plain Lu/Milios system.
    """
    rows, cols, vals = [], [], []
    B = np.zeros((n, 6))
    blk = np.arange(6)
    rr, cc = np.meshgrid(blk, blk, indexing="ij")
    rr, cc = rr.ravel(), cc.ravel()

    def put(bi, bj, M):
        rows.append(6 * bi + rr)
        cols.append(6 * bj + cc)
        vals.append(M.ravel())

    for e in estimates:
        Ci = e.info
        put(e.j, e.j, Ci)
        put(e.k, e.k, Ci)
        put(e.j, e.k, -Ci)
        put(e.k, e.j, -Ci)
        h = Ci @ e.dbar
        B[e.j] += h
        B[e.k] -= h
    if prior_info > 0:
        for i in range(n):
            put(i, i, prior_info * np.eye(6))
    G = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(6 * n, 6 * n)).tocsc()
    keep = np.ones(6 * n, bool)
    keep[6 * fixed: 6 * fixed + 6] = False
    Gr = G[keep][:, keep].tocsc()
    x = _factor_solve(Gr, B.ravel()[keep])
    delta = np.zeros(6 * n)
    delta[keep] = x
    return delta.reshape(n, 6), Gr


def apply_delta(T: np.ndarray, delta: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Apply the small global motion p -> R(w)(p - c) + c + t to each pose (n, 4, 4)."""
    out = np.empty_like(T)
    for i, d in enumerate(delta):
        E = np.eye(4)
        E[:3, :3] = _rodrigues(d[3:])
        E[:3, 3] = centre + d[:3] - E[:3, :3] @ centre
        out[i] = E @ T[i]
    return out


def correspondences(Tj: np.ndarray, Tk: np.ndarray, tree_j: cKDTree, pts_k: np.ndarray,
                    max_dist: float, normals_j: np.ndarray | None = None):
    """Closest-point pairs of scan k's points in scan j's tree; both in the global frame.

    With `normals_j` (scan j's model normals, own frame) also the normals of the paired
    points of j, rotated into the global frame: (a, b, n)."""
    Tjk = np.linalg.solve(Tj, Tk)  # k's frame -> j's frame
    q = pts_k @ Tjk[:3, :3].T + Tjk[:3, 3]
    d, idx = tree_j.query(q, k=1, distance_upper_bound=max_dist, workers=1)
    ok = np.isfinite(d)
    aj = tree_j.data[idx[ok]]
    a = aj @ Tj[:3, :3].T + Tj[:3, 3]
    b = q[ok] @ Tj[:3, :3].T + Tj[:3, 3]
    if normals_j is None:
        return a, b
    return a, b, normals_j[idx[ok]] @ Tj[:3, :3].T


def edge_estimate_plane(a: np.ndarray, b: np.ndarray, nrm: np.ndarray, centre: np.ndarray,
                        min_sigma: float = 1e-3, point_weight: float = 1e-2):
    """The point-to-plane form of `edge_estimate`: only the offset along a's normal counts.

    Point pairs on a scanner's sampling pattern (rings on the ground, 2D beams at grazing
    angles) are not the same surface point, and point-to-point pairs pull the relative pose
    towards zero motion (docs/benchmarks-slam.md); along the normal the offset is unbiased.
    Residual r_i = n_i.(Z_i - M_i D) with J_i = [n_i, m_i x n_i]. The directions the planes
    leave free (z, roll, pitch of a 2D scan; the axis of a corridor) are held by the
    point-to-point system with weight `point_weight`, so the information stays full rank.
    """
    m = 0.5 * (a + b) - centre
    Z = b - a
    J = np.hstack([nrm, np.cross(m, nrm)])  # (n, 6)
    z = np.einsum("ij,ij->i", nrm, Z)
    A = J.T @ J
    g = J.T @ z
    _, Ap, gp = _point_system(m, Z)
    At, gt = A + point_weight * Ap, g + point_weight * gp
    dbar = np.linalg.solve(At, gt)
    r = z - J @ dbar
    rp = Z - (dbar[:3] + np.cross(dbar[3:], m))
    ss = float(r @ r) + point_weight * float(np.einsum("ij,ij->", rp, rp))
    s2 = max(ss / max(len(m) - 6, 1), min_sigma ** 2)
    return dbar, At / s2, float(np.sqrt(np.mean(np.einsum("ij,ij->i", Z, Z))))


def relax(poses: np.ndarray, edges: Sequence[tuple[int, int]], points: Sequence[np.ndarray],
          trees: Sequence[cKDTree], max_dist: float = 0.5, max_iter: int = 20, tol: float = 1e-4,
          fixed: int = 0, min_pairs: int = 30, threads: int | None = None,
          keep_edges: set | None = None, min_sigma: float = 1e-3, max_dist_start: float | None = None,
          normals: Sequence[np.ndarray | None] | None = None) -> LumResult:
    """Relax the poses (n, 4, 4) over the graph `edges` (pairs (j, k), j != k).

    `points[k]` are scan k's (reduced) points in its own frame, `trees[j]` a cKDTree
    over scan j's model points in its own frame. An edge with fewer than `min_pairs`
    pairs is dropped for that iteration unless it is in `keep_edges` (the sequential
    edges: then it keeps the current relative pose with a weak information, so the graph
    stays connected). `max_dist_start` > max_dist: the pairing distance shrinks from it
    to max_dist over the first half of the iterations, so a loop that closes with a gap
    larger than max_dist still finds its pairs. `normals[j]`: scan j's model normals (own
    frame) for point-to-plane edges (`edge_estimate_plane`); None: the paper's point pairs.
    """
    T = np.array(poses, dtype=np.float64)
    n = len(T)
    threads = threads or min(8, os.cpu_count() or 1)
    keep_edges = keep_edges or set()
    res = LumResult(T, 0, False)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        for it in range(1, max_iter + 1):
            centre = T[:, :3, 3].mean(axis=0)
            t0 = time.perf_counter()
            dl = max_dist
            if max_dist_start is not None and max_dist_start > max_dist:
                f = min(1.0, (it - 1) / max(1.0, max_iter / 2 - 1))
                dl = max_dist_start * (max_dist / max_dist_start) ** f

            def one(e, T=T, centre=centre, dl=dl):
                j, k = e
                nj = None if normals is None else normals[j]
                c = correspondences(T[j], T[k], trees[j], points[k], dl, nj)
                a, b = c[0], c[1]
                if len(a) < min_pairs:
                    return None if e not in keep_edges else EdgeEstimate(j, k, np.zeros(6), np.eye(6) * 1e-2, len(a), np.inf)
                if nj is None:
                    dbar, info, rmse = edge_estimate(a, b, centre, min_sigma)
                else:
                    dbar, info, rmse = edge_estimate_plane(a, b, c[2], centre, min_sigma)
                return EdgeEstimate(j, k, dbar, info, len(a), rmse)

            ests = list(pool.map(one, edges))
            res.corr_seconds += time.perf_counter() - t0
            used = [e for e in ests if e is not None]
            res.edges_used, res.edges_dropped = len(used), len(ests) - len(used)
            if not used:
                break
            t0 = time.perf_counter()
            delta, _ = solve_graph(n, used, fixed=fixed)
            res.solve_seconds += time.perf_counter() - t0
            T = apply_delta(T, delta, centre)
            change = float(np.max(np.linalg.norm(delta[:, :3], axis=1) + np.linalg.norm(delta[:, 3:], axis=1)))
            res.changes.append(change)
            res.iterations = it
            res.last_estimates = used
            if change < tol and dl <= max_dist:
                res.converged = True
                break
    res.poses = T
    return res
