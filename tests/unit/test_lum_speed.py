"""LUM's speed-ups (issue 25) keep its numbers: the split 2D solve, the exact recentring of
carried edges, and an edge cache shared by successive relaxations."""

import numpy as np
import pytest

from backend.algorithms import geometry as g
from backend.algorithms import lum
from backend.algorithms.icp import build_tree, voxel_reduce

try:  # the same loop and drift as test_lum's relaxation tests (`loop` is a module fixture)
    from .test_lum import _drifted, loop
except ImportError:  # tests/unit imported as a plain folder
    from test_lum import _drifted, loop  # noqa: F401


def _dense_solve(n, ests, fixed=0):
    """The normal equations solved densely, the reference for solve_graph; fixed: the held
    pose's index, or a boolean mask of the held poses."""
    G = np.zeros((6 * n, 6 * n))
    B = np.zeros(6 * n)
    for e in ests:
        sj, sk = slice(6 * e.j, 6 * e.j + 6), slice(6 * e.k, 6 * e.k + 6)
        G[sj, sj] += e.info
        G[sk, sk] += e.info
        G[sj, sk] -= e.info
        G[sk, sj] -= e.info
        h = e.info @ e.dbar
        B[sj] += h
        B[sk] -= h
    held = np.zeros(n, bool)
    held[fixed] = True
    keep = np.repeat(~held, 6)
    x = np.zeros(6 * n)
    x[keep] = np.linalg.solve(G[np.ix_(keep, keep)], B[keep])
    return x.reshape(n, 6)


def _random_info(rng, planar: bool):
    A = rng.normal(size=(6, 6))
    info = A @ A.T + 6 * np.eye(6)
    if planar:  # no coupling between (x, y, yaw) and (z, roll, pitch), as for 2D point pairs
        p, o = [0, 1, 5], [2, 3, 4]
        info[np.ix_(p, o)] = 0.0
        info[np.ix_(o, p)] = 0.0
    return info


@pytest.mark.parametrize("planar", [True, False])
def test_split_solve_equals_the_full_system(planar):
    rng = np.random.default_rng(3)
    n = 7
    pairs = [(i, i + 1) for i in range(n - 1)] + [(0, 4), (2, 6), (1, 5)]
    ests = [lum.EdgeEstimate(j, k, rng.normal(scale=0.1, size=6), _random_info(rng, planar), 50, 0.01)
            for j, k in pairs]
    delta, G = lum.solve_graph(n, ests, fixed=2)
    np.testing.assert_allclose(delta, _dense_solve(n, ests, fixed=2), atol=1e-10)
    assert G.shape == ((3 if planar else 6) * (n - 1),) * 2


def test_planar_graph_gets_no_out_of_plane_motion():
    """2D edges (D̄ in the plane, decoupled information): the out-of-plane system is not
    solved and its motions are exactly 0, so the poses stay in the plane."""
    rng = np.random.default_rng(4)
    ests = []
    for j, k in [(0, 1), (1, 2), (0, 2)]:
        d = np.zeros(6)
        d[[0, 1, 5]] = rng.normal(scale=0.1, size=3)
        ests.append(lum.EdgeEstimate(j, k, d, _random_info(rng, True), 50, 0.01))
    delta, _ = lum.solve_graph(3, ests)
    assert np.all(delta[:, [2, 3, 4]] == 0.0)
    np.testing.assert_allclose(delta, _dense_solve(3, ests), atol=1e-12)


def test_recentring_is_exact():
    """An edge estimated about centre c and moved to c + u equals the one estimated about
    c + u from the same pairs (D̄ and information)."""
    rng = np.random.default_rng(6)
    a = rng.uniform(-10, 10, (300, 3))
    b = g.transform_points(g.pose_to_matrix([0.05, -0.02, 0.01, 0.01, -0.02, 0.03]), a)
    b += rng.normal(scale=0.01, size=b.shape)
    c, u = np.array([1.0, -2.0, 0.5]), np.array([7.0, 3.0, -1.0])
    d0, i0, _ = lum.edge_estimate(a, b, c)
    d1, i1, _ = lum.edge_estimate(a, b, c + u)
    P, Pi = lum._recentring(u), lum._recentring(-u)
    np.testing.assert_allclose(P @ d0, d1, atol=1e-12)
    np.testing.assert_allclose(Pi.T @ i0 @ Pi, i1, rtol=1e-9, atol=1e-9 * np.abs(i1).max())




def test_cache_carries_searches_into_the_next_relaxation(loop):
    """A growing graph relaxed twice with one cache: the second relaxation starts from the
    first one's searches (its unmoved edges are not searched again) and ends where a
    relaxation with a fresh cache ends (within 2 mm); a relaxation at another pairing
    distance does not use them."""
    _, T, pts, trees = _drifted(loop, [0.01, 0.005, 0.0, 0.0, 0.0, 0.002])
    n = len(T)
    m = n - 3  # the first relaxation sees the first m nodes
    seq = [(i, i + 1) for i in range(n - 1)]
    loops = [(0, n - 1), (1, n - 2), (0, m - 1)]
    kw = dict(max_dist=1.0, max_iter=8, tol=1e-6, threads=2, reuse_dist=0.002, keep_edges=set(seq))
    first_edges = [e for e in seq + loops if max(e) < m]
    cache = lum.EdgeCache()
    r1 = lum.relax(T[:m], first_edges, pts[:m], trees[:m], cache=cache, **kw)
    T2 = T.copy()
    T2[:m] = r1.poses
    for i in range(m, n):  # the new nodes ride on the last relaxed one, as ICP would put them
        T2[i] = r1.poses[m - 1] @ np.linalg.solve(T[m - 1], T[i])
    shared = lum.relax(T2, seq + loops, pts, trees, cache=cache, **kw)
    fresh = lum.relax(T2, seq + loops, pts, trees, **kw)
    assert shared.edges_reused > fresh.edges_reused
    np.testing.assert_allclose(shared.poses[:, :3, 3], fresh.poses[:, :3, 3], atol=2e-3)
    other = lum.relax(T2, seq + loops, pts, trees, cache=cache, **{**kw, "max_dist": 0.8})
    alone = lum.relax(T2, seq + loops, pts, trees, **{**kw, "max_dist": 0.8})
    assert other.edges_reused == alone.edges_reused
    np.testing.assert_array_equal(other.poses, alone.poses)


def test_cached_drop_stays_dropped_until_the_scans_move(loop):
    """An edge dropped for too few pairs is not searched again while its scans stay put:
    every iteration after the first reuses its search."""
    P, scans = loop
    T = g.pose_to_matrix(P[:3])
    pts = [voxel_reduce(s, 0.3) for s in scans[:3]]
    far = pts[2].copy()
    far[len(far) // 10:] += 500.0  # only 10 % of scan 2's points can pair
    pts[2] = far
    trees = [build_tree(voxel_reduce(s, 0.1)) for s in scans[:3]]
    edges = [(0, 1), (1, 2), (0, 2)]
    kw = dict(max_dist=1.0, max_iter=3, tol=0.0, threads=1, keep_edges={(0, 1), (1, 2)}, min_pairs=5,
              min_overlap=0.3)
    r = lum.relax(T, edges, pts, trees, reuse_dist=1e6, **kw)  # (its points 500 m out move far)
    assert r.edges_dropped == 1
    assert r.edges_reused == 2 * len(edges)  # iterations 2 and 3 reuse all three searches
    r = lum.relax(T, edges, pts, trees, reuse_dist=1e-12, **kw)
    assert r.edges_dropped == 1 and r.edges_reused == 0


def test_free_moves_only_the_free_poses(loop):
    """relax(free=...): held poses keep their pose exactly, edges between two held poses are
    neither searched nor used; solve_graph with a mask of held poses agrees with the dense
    system of the free poses."""
    _, T, pts, trees = _drifted(loop, [0.01, 0.005, 0.0, 0.0, 0.0, 0.002])
    n = len(T)
    edges = [(i, i + 1) for i in range(n - 1)] + [(0, n - 1), (1, n - 2), (2, 5)]
    free = np.zeros(n, bool)
    free[n - 4:] = True
    kw = dict(max_dist=1.0, max_iter=5, tol=1e-6, threads=2)
    r = lum.relax(T, edges, pts, trees, free=free, **kw)
    np.testing.assert_array_equal(r.poses[~free], T[~free])
    assert not np.allclose(r.poses[free], T[free])
    touching = [e for e in edges if free[e[0]] or free[e[1]]]
    assert sorted(r.held_edges) == sorted(set(edges) - set(touching)) and r.edges_used <= len(touching)
    rng = np.random.default_rng(8)
    ests = [lum.EdgeEstimate(j, k, rng.normal(scale=0.1, size=6), _random_info(rng, False), 50, 0.01)
            for j, k in edges]
    held = ~free
    delta, _ = lum.solve_graph(n, ests, fixed=held)
    np.testing.assert_allclose(delta, _dense_solve(n, ests, fixed=held), atol=1e-10)
