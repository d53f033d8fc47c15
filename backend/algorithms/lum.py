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
   below `tol` or `max_iter` is reached. Edges whose scans have not moved relative to
   each other since their last search may keep its pairs (`reuse_dist`), as a search
   would find the same ones.

The centre c is the mean of all poses' positions: a linearisation about a point near
the graph keeps the rotation/translation coupling of the system well conditioned.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from .icp import has_normal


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
    edges_reused: int = 0  # edge estimates carried over (over all iterations; see relax's reuse_dist)
    solve_seconds: float = 0.0  # time in the sparse factorisation/solve
    corr_seconds: float = 0.0  # time in the closest-point search
    last_estimates: list = field(default_factory=list)  # EdgeEstimate of the final iteration
    weights: dict = field(default_factory=dict)  # (j, k) -> robust weight of the final iteration (robust > 0)


def _skew(v: np.ndarray) -> np.ndarray:
    """(n, 3) vectors -> (n, 3, 3) cross-product matrices."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b of (n, 3) arrays (np.cross costs several times more on these sizes)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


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
    # M^T Z = [sum Z, sum m x Z]  ((-[m]x)^T Z = [m]x Z = m x Z); sum m x Z from the moments m^T Z
    mz = m.T @ Z
    g = np.array([*Z.sum(axis=0), mz[1, 2] - mz[2, 1], mz[2, 0] - mz[0, 2], mz[0, 1] - mz[1, 0]])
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
    r = Z - (dbar[:3] + _cross(np.broadcast_to(dbar[3:], m.shape), m))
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
    B = np.zeros((n, 6))
    rr, cc = np.divmod(np.arange(36), 6)  # row, column within a 6x6 block (row-major)
    rows, cols, vals = [], [], []
    if estimates:
        J = np.fromiter((e.j for e in estimates), np.int64, len(estimates))
        K = np.fromiter((e.k for e in estimates), np.int64, len(estimates))
        Ci = np.stack([e.info for e in estimates]).reshape(-1, 36)
        h = np.einsum("eij,ej->ei", Ci.reshape(-1, 6, 6), np.stack([e.dbar for e in estimates]))
        np.add.at(B, J, h)
        np.add.at(B, K, -h)
        for bi, bj, sign in ((J, J, 1.0), (K, K, 1.0), (J, K, -1.0), (K, J, -1.0)):
            rows.append((6 * bi[:, None] + rr).ravel())
            cols.append((6 * bj[:, None] + cc).ravel())
            vals.append((sign * Ci).ravel())
    if prior_info > 0:
        d = np.arange(6 * n)
        rows.append(d)
        cols.append(d)
        vals.append(np.full(6 * n, float(prior_info)))
    G = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(6 * n, 6 * n)).tocsc()
    keep = np.ones(6 * n, bool)
    keep[6 * fixed: 6 * fixed + 6] = False
    Gr = G[keep][:, keep].tocsc()
    x = _factor_solve(Gr, B.ravel()[keep])
    delta = np.zeros(6 * n)
    delta[keep] = x
    return delta.reshape(n, 6), Gr


def _rotations(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for (n, 3) rotation vectors -> (n, 3, 3)."""
    th = np.linalg.norm(w, axis=1)
    k = w / np.where(th < 1e-12, 1.0, th)[:, None]
    K = _skew(k)
    s, c = np.sin(th)[:, None, None], (1 - np.cos(th))[:, None, None]
    R = np.eye(3) + s * K + c * (K @ K)
    R[th < 1e-12] = np.eye(3)
    return R


def apply_delta(T: np.ndarray, delta: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Apply the small global motion p -> R(w)(p - c) + c + t to each pose (n, 4, 4)."""
    delta = np.asarray(delta, dtype=np.float64)
    R = _rotations(delta[:, 3:])
    E = np.tile(np.eye(4), (len(delta), 1, 1))
    E[:, :3, :3] = R
    E[:, :3, 3] = centre + delta[:, :3] - R @ centre
    return E @ T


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
    n = normals_j[idx[ok]]
    planar = has_normal(n)
    return a[planar], b[planar], n[planar] @ Tj[:3, :3].T


def edge_estimate_plane(a: np.ndarray, b: np.ndarray, nrm: np.ndarray, centre: np.ndarray,
                        min_sigma: float = 1e-3, point_weight: float = 1e-2):
    """The point-to-plane form of `edge_estimate`: only the offset along a's normal counts.

    Point pairs on a scanner's sampling pattern (rings on the ground, 2D beams at grazing
    angles) are not the same surface point, and point-to-point pairs pull the relative pose
    towards zero motion (docs/benchmarks-slam.md); along the normal the offset is unbiased.
    Residual r_i = n_i.(Z_i - M_i D) with J_i = [n_i, m_i x n_i]. The directions the planes
    leave free (z, roll, pitch of a 2D scan; the axis of a corridor) are held by the
    point-to-point system with weight `point_weight`, so the information stays full rank.
    Keep it small: the point pairs' offsets (voxel spacing, ~0.1-0.5 m) are biased, and at 1e-2
    they still turned each campus edge's yaw by ~0.002 deg at the true poses (1e-4: 0.0005).
    """
    m = 0.5 * (a + b) - centre
    Z = b - a
    J = np.hstack([nrm, _cross(m, nrm)])  # (n, 6)
    z = np.einsum("ij,ij->i", nrm, Z)
    A = J.T @ J
    g = J.T @ z
    _, Ap, gp = _point_system(m, Z)
    At, gt = A + point_weight * Ap, g + point_weight * gp
    dbar = np.linalg.solve(At, gt)
    r = z - J @ dbar
    # point term's |Z - M dbar|^2 from the moments: |Z|^2 - 2 dbar.M^T Z + dbar.M^T M dbar
    zz = float(np.einsum("ij,ij->", Z, Z))
    ssp = max(zz - 2.0 * float(dbar @ gp) + float(dbar @ Ap @ dbar), 0.0)
    ss = float(r @ r) + point_weight * ssp
    s2 = max(ss / max(len(m) - 6, 1), min_sigma ** 2)
    return dbar, At / s2, float(np.sqrt(zz / len(m)))


def batch_point_estimates(T: np.ndarray, edges: Sequence[tuple[int, int]], points: Sequence[np.ndarray],
                          trees: Sequence[cKDTree], max_dist: float, centre: np.ndarray, min_sigma: float = 1e-3,
                          pool: ThreadPoolExecutor | None = None):
    """`correspondences` + `edge_estimate` for many point-pair edges at once.

    The edges are grouped by their tree scan j: one k-d tree query per j over the points of
    all its partners k (in j's frame), and the per-edge sums that `_point_system` needs
    (n, Σm, mᵀm, ΣZ, mᵀZ, Σ|Z|²) by one segmented sum over all pairs, so the Python cost per
    edge is a few array slices instead of a query and a solve each. Returns, per edge in
    order, (pairs, D̄, information, rmse); D̄ etc. are None where an edge has fewer than 7 pairs.
    Same numbers as the per-edge path (up to rounding).
    """
    E = len(edges)
    J = np.fromiter((e[0] for e in edges), np.int64, E)
    order = np.argsort(J, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(J[order])) + 1) if E else []
    Tinv = np.linalg.inv(T)

    def one(grp):
        j = int(J[grp[0]])
        ks = [edges[g][1] for g in grp]
        Tjk = Tinv[j] @ T[ks]  # (g, 4, 4): k's frame -> j's frame
        q = np.concatenate([points[k] @ Tjk[i, :3, :3].T + Tjk[i, :3, 3] for i, k in enumerate(ks)])
        seg = np.repeat(np.asarray(grp), [len(points[k]) for k in ks])
        d, idx = trees[j].query(q, k=1, distance_upper_bound=max_dist, workers=1)
        ok = np.isfinite(d)
        R, t = T[j, :3, :3], T[j, :3, 3]
        a = trees[j].data[idx[ok]] @ R.T + t
        b = q[ok] @ R.T + t
        return seg[ok], a, b

    parts = list(pool.map(one, groups)) if pool is not None else [one(g) for g in groups]
    if parts:
        seg = np.concatenate([p[0] for p in parts])
        a = np.concatenate([p[1] for p in parts])
        b = np.concatenate([p[2] for p in parts])
    else:
        seg, a, b = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    m = 0.5 * (a + b) - centre
    Z = b - a
    F = np.concatenate([np.ones((len(m), 1)), m, (m[:, :, None] * m[:, None, :]).reshape(-1, 9), Z,
                        (m[:, :, None] * Z[:, None, :]).reshape(-1, 9), np.einsum("ij,ij->i", Z, Z)[:, None]], axis=1)
    S = np.zeros((E, F.shape[1]))
    if len(seg):
        srt = np.argsort(seg, kind="stable")
        seg_s = seg[srt]
        starts = np.flatnonzero(np.r_[True, np.diff(seg_s) > 0])
        S[seg_s[starts]] = np.add.reduceat(F[srt], starts, axis=0)
    cnt = S[:, 0].astype(np.int64)
    out = [(int(c), None, None, np.inf) for c in cnt]
    good = np.flatnonzero(cnt >= 7)
    if len(good):
        Sg = S[good]
        n = Sg[:, 0]
        sm, mm, sz, mz, zz = Sg[:, 1:4], Sg[:, 4:13].reshape(-1, 3, 3), Sg[:, 13:16], Sg[:, 16:25].reshape(-1, 3, 3), Sg[:, 25]
        Sk = _skew(sm)
        A = np.zeros((len(good), 6, 6))
        A[:, :3, :3] = n[:, None, None] * np.eye(3)
        A[:, :3, 3:] = -Sk
        A[:, 3:, :3] = Sk
        A[:, 3:, 3:] = np.trace(mm, axis1=1, axis2=2)[:, None, None] * np.eye(3) - mm
        g = np.concatenate([sz, np.stack([mz[:, 1, 2] - mz[:, 2, 1], mz[:, 2, 0] - mz[:, 0, 2],
                                          mz[:, 0, 1] - mz[:, 1, 0]], axis=1)], axis=1)
        dbar = np.linalg.solve(A, g[:, :, None])[:, :, 0]
        # |Z - M D̄|² = Σ|Z|² - 2 D̄·MᵀZ + D̄ᵀ MᵀM D̄
        ss = np.maximum(zz - 2.0 * np.einsum("ei,ei->e", dbar, g) + np.einsum("ei,eij,ej->e", dbar, A, dbar), 0.0)
        s2 = np.maximum(ss / np.maximum(3 * n - 6, 1), min_sigma ** 2)
        info = A / s2[:, None, None]
        rmse = np.sqrt(zz / n)
        for i, e in enumerate(good):
            out[e] = (int(cnt[e]), dbar[i], info[i], float(rmse[i]))
    return out


def misalignment(est: EdgeEstimate, d: np.ndarray) -> float:
    """RMS displacement (m) of a point-pair edge's pairs under the small motion d (6,).

    For point pairs MᵀM = n·C⁻¹·s² with n on the diagonal of its translation block, so
    |M d|²/n = dᵀ C⁻¹ d / C⁻¹[0, 0], whatever the edge's noise estimate s².
    """
    return float(np.sqrt(max(d @ est.info @ d, 0.0) / est.info[0, 0]))


def cauchy_weights(ests: Sequence[EdgeEstimate], delta: np.ndarray, scale: float,
                   skip: set) -> np.ndarray:
    """Per edge the Cauchy weight 1 / (1 + (m / scale)²) of its misalignment m (m) with the
    solved motions delta (n, 6): m is what the edge's pairs would still have to move to agree
    with the graph's solution, D̄ - (delta_j - delta_k) (see `misalignment`). Edges in `skip`
    keep weight 1."""
    if not ests:
        return np.ones(0)
    J = np.fromiter((e.j for e in ests), np.int64, len(ests))
    K = np.fromiter((e.k for e in ests), np.int64, len(ests))
    C = np.stack([e.info for e in ests])
    r = np.stack([e.dbar for e in ests]) - (delta[J] - delta[K])
    m2 = np.maximum(np.einsum("ei,eij,ej->e", r, C, r), 0.0) / C[:, 0, 0]
    w = 1.0 / (1.0 + m2 / scale ** 2)
    w[[(e.j, e.k) in skip for e in ests]] = 1.0
    return w


def solve_robust(n: int, ests: Sequence[EdgeEstimate], fixed: int, scale: float, skip: set,
                 rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """`solve_graph` with the edges not in `skip` re-weighted by `cauchy_weights`
    (iteratively re-weighted least squares on the linearised system, `rounds` solves).

    A loop edge between scans of different places (a loop closed at the wrong place, or a
    few pairs that matched by chance) disagrees with what the rest of the graph says about
    its two poses; at full weight its information s²(MᵀM)⁻¹ pulls the graph as hard as a
    true match. Returns the motions and the final weights."""
    w = np.ones(len(ests))
    delta = None
    for _ in range(max(1, rounds)):
        scaled = [e if wi == 1.0 else EdgeEstimate(e.j, e.k, e.dbar, e.info * wi, e.pairs, e.rmse)
                  for e, wi in zip(ests, w)]
        delta, _ = solve_graph(n, scaled, fixed=fixed)
        w = cauchy_weights(ests, delta, scale, skip)
    return delta, w


def _moved_by(rel0: np.ndarray, Tj: np.ndarray, Tk: np.ndarray, reach) -> np.ndarray | float:
    """Largest displacement (bound) in j's frame of a point of k within `reach` of k's origin
    between the relative pose rel0 and the current inv(Tj) Tk (single or stacked (e, 4, 4))."""
    D = np.linalg.solve(rel0, np.linalg.solve(Tj, Tk))
    angle = np.arccos(np.clip(0.5 * (np.trace(D[..., :3, :3], axis1=-2, axis2=-1) - 1.0), -1.0, 1.0))
    return np.linalg.norm(D[..., :3, 3], axis=-1) + angle * np.asarray(reach)


def relax(poses: np.ndarray, edges: Sequence[tuple[int, int]], points: Sequence[np.ndarray],
          trees: Sequence[cKDTree], max_dist: float = 0.5, max_iter: int = 20, tol: float = 1e-4,
          fixed: int = 0, min_pairs: int = 30, threads: int | None = None,
          keep_edges: set | None = None, min_sigma: float = 1e-3, max_dist_start: float | None = None,
          normals: Sequence[np.ndarray | None] | None = None, reuse_dist: float = 0.0,
          min_overlap: float = 0.0, robust: float = 0.0, robust_rounds: int = 3,
          settled: set | None = None, point_weight: float = 1e-2) -> LumResult:
    """Relax the poses (n, 4, 4) over the graph `edges` (pairs (j, k), j != k).

    `points[k]` are scan k's (reduced) points in its own frame, `trees[j]` a cKDTree
    over scan j's model points in its own frame. An edge with fewer than `min_pairs`
    pairs is dropped for that iteration unless it is in `keep_edges` (the sequential
    edges: then it keeps the current relative pose with a weak information, so the graph
    stays connected). `max_dist_start` > max_dist: the pairing distance shrinks from it
    to max_dist over the first half of the iterations, so a loop that closes with a gap
    larger than max_dist still finds its pairs. `normals[j]`: scan j's model normals (own
    frame) for point-to-plane edges (`edge_estimate_plane`); None: the paper's point pairs.

    `reuse_dist` > 0: once the pairing distance is at max_dist, an edge whose scans moved
    relative to each other so little since its last closest-point search that no point of
    scan k moved more than `reuse_dist` (m) in scan j's frame keeps that search's pairs: its
    D̄ is carried over minus the motion applied since (D̄ - (delta_j - delta_k), exact for
    fixed pairs in the linear model), its information unchanged. Late iterations move most
    scans by well under a millimetre, so their searches would find the same pairs again.
    (The centre moves between iterations too; its effect on a carried D̄ is the product of
    two small motions and is left out.) Convergence is declared only after an iteration
    that searched every edge. 0: every edge is searched every iteration.

    `min_overlap` > 0: an edge that is not in `keep_edges` also needs at least this fraction
    of scan k's points paired (at the iteration's pairing distance), else it is dropped for
    that iteration: a loop edge between two poorly aligned scans pairs a few points by chance
    (scans of one place seen from another heading, or a loop closed at the wrong place), and
    its information, s^2 (M^T M)^-1 from those few pairs, would pin the wrong alignment as
    firmly as a good match.

    `robust` > 0 (point pairs only): each iteration's linear system is solved by iteratively
    re-weighted least squares (`solve_robust`, `robust_rounds` solves), every edge not in
    `keep_edges` weighted by a Cauchy kernel of its misalignment with the solution (the RMS
    motion its pairs would still need, m) at scale `robust`. 0: the plain Lu/Milios system.

    `settled`: edges whose scans are already aligned (e.g. the sequential edges and the loop
    edges an earlier relaxation used at its end) are paired at `max_dist` from the first
    iteration; only the others follow the `max_dist_start` schedule. At the wide distance an
    aligned edge pairs points of neighbouring structures too, and each relaxation would first
    pull the whole graph away from its last solution (Intel: a 0.4 m step at every
    relaxation's first iteration) and spend its iterations coming back.
    """
    if robust > 0 and normals is not None:
        raise ValueError("relax: robust re-weighting is for point-pair edges (normals=None)")
    T = np.array(poses, dtype=np.float64)
    n = len(T)
    edges = [(int(j), int(k)) for j, k in edges]
    threads = threads or min(8, os.cpu_count() or 1)
    keep_edges = keep_edges or set()
    settled = settled or set()
    res = LumResult(T, 0, False)
    # per edge: (estimate, relative pose inv(T_j) T_k at its search), for reuse_dist
    carried: dict = {}
    verify = False  # a change below tol with carried edges: search every edge once more before stopping
    need = [min_overlap * len(p) for p in points]
    reach = [float(np.sqrt((p * p).sum(axis=1).max())) if len(p) else 0.0 for p in points] if reuse_dist > 0 else []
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
                if e in settled:
                    dl = max_dist
                nj = None if normals is None else normals[j]
                c = correspondences(T[j], T[k], trees[j], points[k], dl, nj)
                a, b = c[0], c[1]
                if len(a) < (min_pairs if e in keep_edges else max(min_pairs, need[k])):
                    return None if e not in keep_edges else EdgeEstimate(j, k, np.zeros(6), np.eye(6) * 1e-2, len(a), np.inf)
                if nj is None:
                    dbar, info, rmse = edge_estimate(a, b, centre, min_sigma)
                else:
                    dbar, info, rmse = edge_estimate_plane(a, b, c[2], centre, min_sigma, point_weight)
                return EdgeEstimate(j, k, dbar, info, len(a), rmse)

            search, reused = list(edges), {}
            if reuse_dist > 0 and dl <= max_dist and carried and not verify:
                cand = [e for e in edges if e in carried]
                if cand:
                    jj, kk = np.array(cand).T
                    moved = _moved_by(np.stack([carried[e][1] for e in cand]), T[jj], T[kk], np.asarray(reach)[kk])
                    reused = {e: carried[e][0] for e, mv in zip(cand, moved) if mv < reuse_dist}
                search = [e for e in edges if e not in reused]
            if normals is None:  # point pairs: all edges in one batch (grouped by tree, in parallel)
                fresh = {}
                if dl > max_dist and settled:
                    wide = [e for e in search if e not in settled]
                    narrow = [e for e in search if e in settled]
                    batch = (batch_point_estimates(T, wide, points, trees, dl, centre, min_sigma, pool)
                             + batch_point_estimates(T, narrow, points, trees, max_dist, centre, min_sigma, pool))
                    search = wide + narrow
                else:
                    batch = batch_point_estimates(T, search, points, trees, dl, centre, min_sigma, pool)
                for e, (npairs, dbar, info, rmse) in zip(search, batch):
                    if dbar is not None and npairs >= (min_pairs if e in keep_edges else max(min_pairs, need[e[1]])):
                        fresh[e] = EdgeEstimate(e[0], e[1], dbar, info, npairs, rmse)
                    elif e in keep_edges:
                        fresh[e] = EdgeEstimate(e[0], e[1], np.zeros(6), np.eye(6) * 1e-2, npairs, np.inf)
                    else:
                        fresh[e] = None
            else:
                fresh = dict(zip(search, pool.map(one, search)))
            ests = [reused[e] if e in reused else fresh[e] for e in edges]
            res.edges_reused += len(reused)
            if reuse_dist > 0 and dl <= max_dist:
                for e, est in fresh.items():
                    if est is not None and np.isfinite(est.rmse):  # real pairs, not the weak fallback
                        carried[e] = (est, np.linalg.solve(T[e[0]], T[e[1]]))
                    else:
                        carried.pop(e, None)
            res.corr_seconds += time.perf_counter() - t0
            used = [e for e in ests if e is not None]
            res.edges_used, res.edges_dropped = len(used), len(ests) - len(used)
            if not used:
                break
            t0 = time.perf_counter()
            if robust > 0:
                delta, wts = solve_robust(n, used, fixed, robust, keep_edges, robust_rounds)
                res.weights = {(e.j, e.k): float(w) for e, w in zip(used, wts)}
            else:
                delta, _ = solve_graph(n, used, fixed=fixed)
            res.solve_seconds += time.perf_counter() - t0
            T = apply_delta(T, delta, centre)
            for e, (est, rel) in carried.items():  # the pairs' offset after this motion
                carried[e] = (EdgeEstimate(est.j, est.k, est.dbar - (delta[est.j] - delta[est.k]), est.info,
                                           est.pairs, est.rmse), rel)
            change = float(np.max(np.linalg.norm(delta[:, :3], axis=1) + np.linalg.norm(delta[:, 3:], axis=1)))
            res.changes.append(change)
            res.iterations = it
            res.last_estimates = used
            if change < tol and dl <= max_dist:
                if not reused:
                    res.converged = True
                    break
                verify = True  # carried pairs converge by construction; the search must agree
            else:
                verify = False
    res.poses = T
    return res
