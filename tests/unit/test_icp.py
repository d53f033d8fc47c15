import numpy as np
import pytest

from backend.algorithms import geometry as g
from backend.algorithms import icp

try:
    from .slam_world import make_scans, world_points
except ImportError:  # tests/unit imported as a plain folder
    from slam_world import make_scans, world_points


def _err(T_true, T_est):
    E = g.invert(T_true) @ T_est
    return np.linalg.norm(E[:3, 3]), np.degrees(g.rotation_angle(E[:3, :3]))


def test_horn_recovers_exact_rigid_transform():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(50, 3))
    T = g.pose_to_matrix([0.3, -0.2, 0.1, 0.4, -0.3, 2.5])
    np.testing.assert_allclose(icp.horn(A, g.transform_points(T, A)), T, atol=1e-12)


def test_horn_is_least_squares_under_noise():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(2000, 3)) * 5
    T = g.pose_to_matrix([1, 2, 3, 0.1, 0.2, 0.3])
    B = g.transform_points(T, A) + rng.normal(0, 0.01, A.shape)
    H = icp.horn(A, B)
    best = np.sum((B - g.transform_points(H, A)) ** 2)
    worse = np.sum((B - g.transform_points(T, A)) ** 2)
    assert best <= worse + 1e-9


def test_voxel_reduce_keeps_one_centroid_per_voxel():
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.5, 0.2, 0.2]])
    out = icp.voxel_reduce(pts, 1.0)
    assert len(out) == 2
    assert any(np.allclose(o, [0.2, 0.2, 0.2]) for o in out)
    assert np.array_equal(icp.voxel_reduce(pts, 0.0), pts)


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(2)
    W = world_points(rng, density=15)
    P = np.array([[0, 0, 0.5, 0, 0, 0.1], [1.2, 0.3, 0.55, 0.01, -0.02, 0.2]])
    s = make_scans(W, P, rng, keep=0.4)
    Ts = g.pose_to_matrix(P)
    return s[1], s[0], np.linalg.solve(Ts[0], Ts[1])  # source, target, true source->target


@pytest.mark.parametrize("method", ["point", "plane"])
def test_icp_recovers_relative_pose_of_two_scans(pair, method):
    src, tgt, T_true = pair
    init = g.pose_to_matrix([1.0, 0.0, 0.0, 0, 0, 0.0])  # ~0.35 m and 6 deg off
    r = icp.icp(icp.voxel_reduce(src, 0.2), tgt, init=init, max_dist=1.0, max_iter=60, tol=1e-6, method=method)
    r = icp.icp(icp.voxel_reduce(src, 0.2), tgt, init=r.transform, max_dist=0.3, max_iter=60, tol=1e-7, method=method)
    dt, dr = _err(T_true, r.transform)
    assert dt < 0.02 and dr < 0.1, (dt, dr)
    assert r.pairs > 500 and r.rmse < 0.2 and r.iterations >= 1


def test_icp_without_pairs_reports_not_converged():
    a = np.zeros((10, 3))
    r = icp.icp(a + 100.0, a + np.arange(10)[:, None], max_dist=0.5)
    assert not r.converged and r.pairs == 0

# The real-scan check (uos/scan000.3d, known transform within 1 cm / 0.1 deg) runs through the
# CLI in tests/integration/test_slam_cli.py.


def test_smallest_eigenvector_matches_eigh():
    rng = np.random.default_rng(3)
    # Flat, elongated and round neighbourhoods, plus an isotropic and a zero matrix.
    X = rng.normal(size=(500, 10, 3)) * rng.choice([[1, 1, 0.01], [1, 0.05, 0.01], [1, 1, 1]], size=500)[:, None, :]
    X = X - X.mean(axis=1, keepdims=True)
    C = np.concatenate([np.einsum("nki,nkj->nij", X, X), [np.eye(3), np.zeros((3, 3))]])
    v = icp.smallest_eigenvector(C)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    w, V = np.linalg.eigh(C[:500])
    separated = (w[:, 1] - w[:, 0]) > 1e-6 * w[:, 2]
    dots = np.abs(np.einsum("ij,ij->i", v[:500], V[:, :, 0]))
    assert separated.sum() > 400 and dots[separated].min() > 1 - 1e-9
    # Wherever it is not unique, it is still an eigenvector of the smallest eigenvalue.
    r = np.einsum("nij,nj->ni", C[:500], v[:500]) - w[:, :1] * v[:500]
    assert np.abs(r).max() < 1e-6 * np.abs(w).max()


def test_normals_at_some_points_equal_those_of_all():
    rng = np.random.default_rng(4)
    P = rng.uniform(-5, 5, (400, 3)) * [1, 1, 0.02]
    at = np.array([3, 10, 11, 200, 399])
    np.testing.assert_array_equal(icp.estimate_normals(P, at=at), icp.estimate_normals(P)[at])
    assert np.abs(icp.estimate_normals(P, at=at)[:, 2]).min() > 0.99


def test_knn_indices_are_the_k_nearest_points_in_order():
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(9)
    P, q = rng.uniform(0, 10, (3000, 3)), rng.uniform(-1, 11, (500, 3))
    got = icp.knn_indices(P, q, 20)
    d, want = cKDTree(P).query(q, k=20)
    assert got.shape == (500, 20)
    np.testing.assert_array_equal(got, want)  # random points: no ties
    np.testing.assert_allclose(np.linalg.norm(P[got] - q[:, None], axis=2), d, atol=1e-12)


def test_neighbourhood_covariances_equal_the_scatter_matrices():
    rng = np.random.default_rng(10)
    P = rng.normal(size=(300, 3)) * [3, 1, 0.1]
    idx = rng.integers(0, 300, (50, 12))
    nb = P[idx] - P[idx].mean(axis=1, keepdims=True)
    np.testing.assert_allclose(icp.neighbourhood_covariances(P, idx), nb.transpose(0, 2, 1) @ nb, atol=1e-12)


def test_symmetric_eigenvalues_match_numpy():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(2000, 3, 3))
    C = A @ A.transpose(0, 2, 1)
    C[:5] = np.diag([1.0, 1.0, 2.0])  # repeated eigenvalues
    C[5] = 0.0
    np.testing.assert_allclose(icp.symmetric_eigenvalues(C), np.linalg.eigvalsh(C), atol=1e-9)


def test_planarity_drops_normals_of_lines_and_corners_and_keeps_planes():
    rng = np.random.default_rng(8)
    wall = np.c_[np.zeros(400), rng.uniform(0, 4, 400), rng.uniform(0, 4, 400)]  # plane x = 0
    line = np.c_[np.full(60, 10.0), np.full(60, 10.0), np.linspace(0, 3, 60)]  # one vertical scan line
    a = rng.uniform(0, 0.3, (200, 2))
    corner = np.r_[np.c_[a[:100], np.zeros(100)] + [20, 0, 0], np.c_[np.zeros(100), a[100:]] + [20, 0, 0]]
    P = np.r_[wall, line, corner] + rng.normal(0, 0.002, (660, 3))
    n = icp.estimate_normals(P, planarity=0.1)
    keep = np.any(n != 0, axis=1)
    assert keep[:400].mean() > 0.97 and np.abs(n[:400][keep[:400], 0]).min() > 0.99
    assert not keep[400:460].any()  # a line has no normal
    d_edge = np.abs(P[460:, 0] - 20) + np.abs(P[460:, 2])
    assert (d_edge < 0.05).sum() > 20 and keep[460:][d_edge < 0.05].mean() < 0.5  # mixed neighbourhoods
    assert keep[460:][d_edge > 0.15].all()  # a face of the corner is a plane
    # off: the line gets some normal anyway (any unit vector across it)
    assert np.allclose(np.linalg.norm(icp.estimate_normals(P)[400:460], axis=1), 1.0)


def test_several_planarity_gates_give_what_each_gate_gives_alone():
    rng = np.random.default_rng(10)
    wall = np.c_[np.zeros(300), rng.uniform(0, 4, 300), rng.uniform(0, 4, 300)]
    a = rng.uniform(0, 0.3, (200, 2))
    corner = np.r_[np.c_[a[:100], np.zeros(100)] + [20, 0, 0], np.c_[np.zeros(100), a[100:]] + [20, 0, 0]]
    P = np.r_[wall, corner] + rng.normal(0, 0.01, (500, 3))
    loose, strict, off = icp.estimate_normals(P, k=20, planarity=(0.1, 0.01, 0.0))
    np.testing.assert_array_equal(loose, icp.estimate_normals(P, k=20, planarity=0.1))
    np.testing.assert_array_equal(strict, icp.estimate_normals(P, k=20, planarity=0.01))
    np.testing.assert_array_equal(off, icp.estimate_normals(P, k=20))
    kept = lambda n: int(np.any(n != 0, axis=1).sum())
    assert kept(strict) < kept(loose) < kept(off) == len(P)


def test_point_to_plane_icp_skips_pairs_on_zero_normals():
    rng = np.random.default_rng(9)
    X = rng.uniform(-5, 5, (3000, 3)) * [1, 1, 0]  # floor
    Y = np.c_[rng.uniform(-5, 5, 1500), np.full(1500, 5.0), rng.uniform(0, 3, 1500)]  # wall y = 5
    Z = np.c_[np.full(1500, 5.0), rng.uniform(-5, 5, 1500), rng.uniform(0, 3, 1500)]  # wall x = 5
    tgt = np.r_[X, Y, Z]
    nrm = np.r_[np.tile([0, 0, 1.0], (3000, 1)), np.tile([0, 1.0, 0], (1500, 1)), np.tile([1.0, 0, 0], (1500, 1))]
    T = g.pose_to_matrix([0.05, -0.03, 0.02, 0.0, 0.0, 0.01])
    src = g.transform_points(g.invert(T), tgt)
    full = icp.icp(src, tgt, method="plane", target_normals=nrm, max_dist=0.3)
    e_t, e_r = _err(T, full.transform)
    assert e_t < 1e-6 and e_r < 1e-6
    # Wrong normals on one wall pull the result off; marked as "no plane" they are skipped.
    bad = nrm.copy()
    bad[3000:4500] = [1.0, 0, 0]
    assert _err(T, icp.icp(src, tgt, method="plane", target_normals=bad, max_dist=0.3).transform)[0] > 1e-3
    bad[3000:3500] = 0.0
    bad[3500:4500] = [0, 1.0, 0]
    r = icp.icp(src, tgt, method="plane", target_normals=bad, max_dist=0.3)
    assert _err(T, r.transform)[0] < 1e-6 and r.pairs <= len(src) - 500


def test_closest_points_cache_answers_as_a_full_search():
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(11)
    model = rng.uniform(0, 10, (4000, 3))
    tree = cKDTree(model)
    search = icp.ClosestPoints(tree, max_dist=0.3, workers=1, k=6)
    q = rng.uniform(-1, 11, (1500, 3))
    for step in (0.0, 0.002, 0.01, 0.05, 0.002, 0.4, 0.001):  # small moves keep the cache, large ones rebuild
        q = q + rng.normal(0, step, q.shape)
        d, j = search(q)
        d0, j0 = tree.query(q, k=1, distance_upper_bound=0.3)
        np.testing.assert_allclose(d, d0, atol=1e-12)
        np.testing.assert_array_equal(np.where(np.isinf(d0), -1, j), np.where(np.isinf(d0), -1, j0))


def test_icp_with_and_without_the_candidate_cache_agree():
    rng = np.random.default_rng(12)
    model = world_points(rng, size=30.0)
    T = g.pose_to_matrix([0.2, -0.1, 0.0, 0.0, 0.0, np.radians(3.0)])
    src = g.invert(T)[:3, :3] @ model[::3].T
    src = src.T + g.invert(T)[:3, 3] + rng.normal(0, 0.005, (len(src.T), 3))
    a = icp.icp(src, model, max_dist=0.5, max_iter=60, tol=1e-9, cache_k=6)
    b = icp.icp(src, model, max_dist=0.5, max_iter=60, tol=1e-9, cache_k=0)
    assert a.iterations == b.iterations and a.pairs == b.pairs
    np.testing.assert_allclose(a.transform, b.transform, atol=1e-9)
