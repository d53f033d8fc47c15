import numpy as np
import pytest

from backend.algorithms import geometry as g
from backend.algorithms import slam

try:
    from .slam_world import drifting_odometry, make_scans, square_path, world_points
except ImportError:  # tests/unit imported as a plain folder
    from slam_world import drifting_odometry, make_scans, square_path, world_points


@pytest.fixture(scope="module")
def run():
    rng = np.random.default_rng(1)
    W = world_points(rng, density=10)
    P = square_path(18)
    scans = make_scans(W, P, rng, keep=0.3)
    O = drifting_odometry(P, rng)
    cfg = slam.SlamConfig(loop_min_gap=8, lum_voxel=0.25)  # the test world is sparse
    results = {s: slam.run_strategy(scans, O, s, cfg) for s in slam.STRATEGIES}
    return P, O, scans, results


def _pos_err(P, poses):
    return np.linalg.norm(poses[:, :2] - P[:, :2], axis=1)


def test_strategies_beat_odometry_and_lum_closes_the_loop(run):
    P, O, _, res = run
    odo = _pos_err(P, O).max()
    errs = {s: _pos_err(P, r.poses).max() for s, r in res.items()}
    assert odo > 1.0
    assert all(e < 0.1 for e in errs.values()), errs
    assert errs["metascan-icp"] <= errs["pairwise-icp"] + 0.005, errs
    assert errs["pairwise-lum"] < errs["pairwise-icp"], errs
    assert res["pairwise-lum"].relaxations and not res["pairwise-icp"].relaxations
    assert res["pairwise-lum"].relaxations[0]["iterations"] >= 1


def test_history_and_timings_are_recorded(run):
    P, _, _, res = run
    n = len(P)
    for r in res.values():
        assert r.poses.shape == (n, 6)
        for k in ("icp", "lum", "total"):
            assert r.timings[k].shape == (n,)
        assert np.all(r.timings["total"][1:] > 0)
        # The last history entry of each scan is its final pose.
        for i in (0, n // 2, n - 1):
            last = np.flatnonzero(r.history_scan == i)[-1]
            np.testing.assert_allclose(r.history_poses[last], r.poses[i], atol=1e-9)
    lum_r = res["metascan-lum"]
    assert set(np.unique(lum_r.history_type)) == {slam.FRAME_ICP, slam.FRAME_LUM}
    assert len(lum_r.edges) > n - 1  # sequential edges plus loop edges


@pytest.mark.parametrize("method", ["point", "plane"])
def test_capped_voxel_map_metascan_matches_exact_metascan(run, method):
    P, O, scans, _res = run
    exact = slam.run_strategy(scans[:10], O[:10], "metascan-icp", slam.SlamConfig(exact_metascan=True, method=method))
    capped = slam.run_strategy(scans[:10], O[:10], "metascan-icp", slam.SlamConfig(max_per_voxel=20, method=method))
    assert np.linalg.norm(capped.poses[:, :2] - P[:10, :2], axis=1).max() < 0.1
    Te, Tc = g.pose_to_matrix(exact.poses), g.pose_to_matrix(capped.poses)
    E = np.linalg.solve(Te, Tc)
    assert np.linalg.norm(E[:, :3, 3], axis=1).max() < 0.01
    assert np.degrees(g.rotation_angle(E[:, :3, :3])).max() < 0.05


def test_voxel_map_caps_points_per_voxel():
    m = slam.VoxelMap(voxel=1.0, max_per_voxel=3, tile=10.0)
    pts = np.tile([[0.5, 0.5, 0.5]], (10, 1)) + np.arange(10)[:, None] * 1e-3
    m.add(pts)
    m.add(pts + [20.0, 0, 0])
    assert len(m) == 6
    near = m.points_near(np.array([-1.0, -1, -1]), np.array([2.0, 2, 2]))
    np.testing.assert_allclose(near, pts[:3])  # the first points are kept
    m.add(pts + [40.0, 0, 0], normals=np.tile([0, 0, 1.0], (10, 1)))
    p, nrm = m.points_near(np.array([39.0, -1, -1]), np.array([42.0, 2, 2]), with_normals=True)
    assert len(p) == 3 and np.allclose(nrm, [0, 0, 1])


def test_loop_detection_3d_misses_what_2d_finds():
    # Two poses 3 m apart in the plane but 4 m apart in height (elevation drift).
    T = g.pose_to_matrix(np.array([[0, 0, 0, 0, 0, 0], [10, 0, 0, 0, 0, 0], [0, 3, 4.0, 0, 0, 0]]))
    assert slam.detect_loop_edges(T, 2, slam.SlamConfig(loop_dist=4.5)) == []
    assert slam.detect_loop_edges(T, 2, slam.SlamConfig(loop_dist=4.5, loop_2d=True)) == [(0, 2)]


def test_unknown_strategy_is_refused():
    with pytest.raises(ValueError, match="strategy"):
        slam.run_strategy([np.zeros((5, 3))], np.zeros((1, 6)), "magic")


def test_point_to_plane_lum_closes_the_loop_too(run):
    """With point-to-plane ICP, LUM's edges are point-to-plane as well (lum_method 'auto'), or
    the paper's point pairs when asked."""
    P, O, scans, _ = run
    errs = {}
    for lm in ("auto", "point"):
        cfg = slam.SlamConfig(loop_min_gap=8, lum_voxel=0.25, method="plane", lum_method=lm)
        r = slam.run_strategy(scans, O, "pairwise-lum", cfg)
        assert r.relaxations and r.relaxations[0]["edges_used"] > len(P) - 1
        errs[lm] = _pos_err(P, r.poses).max()
    assert errs["auto"] < 0.1 and errs["point"] < 0.1, errs
    assert errs["auto"] != errs["point"]  # a different edge model was used
    with pytest.raises(ValueError, match="lum_method"):
        slam.run_strategy(scans[:3], O[:3], "pairwise-lum", slam.SlamConfig(lum_method="line"))


def test_lum_edges_gate_their_normals_apart_from_icp(run):
    """lum_normal_planarity gates the normals of LUM's plane edges only; ICP keeps normal_planarity's."""
    _P, O, scans, _ = run
    go = lambda **kw: slam.run_strategy(scans, O, "pairwise-lum", slam.SlamConfig(
        loop_min_gap=8, lum_voxel=0.25, method="plane", normal_planarity=0.05, **kw))
    same, explicit, strict = go(), go(lum_normal_planarity=0.05), go(lum_normal_planarity=0.002)
    np.testing.assert_array_equal(explicit.poses, same.poses)
    first = same.relaxations[0]["step"]
    assert strict.relaxations[0]["step"] == first
    before = lambda r: r.history_poses[(r.history_type == slam.FRAME_ICP) & (r.history_step < first)]
    np.testing.assert_array_equal(before(strict), before(same))  # ICP: the same normals
    assert not np.allclose(strict.poses, same.poses, atol=1e-6)  # LUM: other normals


def test_voxel_map_keeps_the_first_arrivals_batch_by_batch():
    """Adding in batches keeps the first max_per_voxel points of every voxel in arrival
    order, as one sort of all points would; normals are asked for the kept points only."""
    rng = np.random.default_rng(5)
    batches = [rng.uniform(0, 30, (2000, 3)) * [1, 1, 0.1] for _ in range(4)]
    m = slam.VoxelMap(voxel=1.0, max_per_voxel=4, tile=10.0)
    asked = []

    def normals(at):
        asked.append(at)
        return np.tile([0, 0, 1.0], (len(at), 1))

    kept_all = [m.add(b, normals) for b in batches]
    for at, kept in zip(asked, kept_all):
        np.testing.assert_array_equal(np.sort(at), kept)
    allp = np.vstack(batches)
    keys = np.floor(allp).astype(int)
    seen: dict = {}
    want = []
    for p, k in zip(allp, map(tuple, keys)):
        if seen.get(k, 0) < 4:
            seen[k] = seen.get(k, 0) + 1
            want.append(p)
    got, nrm = m.points_near(np.array([-1.0, -1, -1]), np.array([40.0, 40, 40]), with_normals=True)
    assert len(m) == len(want) == len(got) == sum(len(k) for k in kept_all)
    order = lambda a: a[np.lexsort(a.T)]
    np.testing.assert_array_equal(order(got), order(np.array(want)))
    assert np.all(nrm == [0, 0, 1.0])


def test_tree_union_answers_as_one_tree():
    from scipy.spatial import cKDTree

    from backend.algorithms.voxel_map import TreeUnion
    rng = np.random.default_rng(6)
    A, B, q = rng.uniform(0, 10, (3000, 3)), rng.uniform(0, 10, (500, 3)), rng.uniform(-1, 11, (400, 3))
    one, two = cKDTree(np.vstack([A, B])), TreeUnion(cKDTree(A), cKDTree(B))
    for k, bound in ((1, 0.3), (6, 0.6)):
        d1, i1 = one.query(q, k=k, distance_upper_bound=bound)
        d2, i2 = two.query(q, k=k, distance_upper_bound=bound)
        np.testing.assert_array_equal(d1, d2)
        np.testing.assert_array_equal(np.where(np.isinf(d1), -1, i1), np.where(np.isinf(d2), -1, i2))


def test_local_model_holds_every_point_a_fresh_crop_would():
    from backend.algorithms.voxel_map import LocalModel
    rng = np.random.default_rng(7)
    m = slam.VoxelMap(voxel=0.5, max_per_voxel=2, tile=5.0)
    local = LocalModel(m, refresh=4)
    for step in range(9):
        m.add(rng.uniform(0, 20, (300, 3)) + [step, 0, 0], np.tile([0, 0, 1.0], (300, 1)))
        lo, hi = np.array([step + 2.0, 2, 2]), np.array([step + 8.0, 8, 8])
        tree, nrm = local.around(lo, hi)
        want = m.points_near(lo, hi)
        assert len(nrm) == tree.n
        d, _ = tree.query(want, k=1)
        assert np.all(d == 0)  # every point of the crop is in the model
        if step == 8:  # rebuilt after the last clear, and the old points are gone
            m.clear()
            m.add(want[:5])
            tree, nrm = local.around(lo, hi)
            assert tree.n == 5 and nrm is None


def test_local_model_is_kept_while_the_box_stays_in_its_tiles():
    from backend.algorithms.voxel_map import LocalModel
    rng = np.random.default_rng(8)
    m = slam.VoxelMap(voxel=0.5, max_per_voxel=2, tile=5.0)
    m.add(rng.uniform(0, 30, (3000, 3)), np.tile([0, 0, 1.0], (3000, 1)))
    local = LocalModel(m, refresh=10)
    local.around(np.array([11.0, 11, 11]), np.array([13.0, 13, 13]))
    base = local.base  # tiles overlapping [6, 18]: the extent [5, 20) is covered
    for lo in (5.2, 6.0, 7.5):  # beyond the grown box [6, 18], inside the tiles' extent
        m.add(rng.uniform(0, 30, (50, 3)), np.tile([0, 0, 1.0], (50, 1)))
        tree, nrm = local.around(np.full(3, lo), np.full(3, 19.5))
        assert local.base is base and len(nrm) == tree.n
        d, _ = tree.query(m.points_near(np.full(3, lo), np.full(3, 19.5)), k=1)
        assert np.all(d == 0)
    local.around(np.full(3, 6.0), np.full(3, 20.0))  # touches the next tile: rebuilt
    assert local.base is not base


def test_config_overrides_are_checked_by_field():
    ok = slam.SlamConfig.check_overrides({"voxel": 1, "normal_k": np.int64(5), "stages": [[0.3, 10]],
                                          "loop_2d": True, "min_turn": np.radians(10.0)})
    assert ok["voxel"] == 1.0 and isinstance(ok["voxel"], float) and ok["normal_k"] == 5
    assert ok["stages"] == ([0.3, 10],) and ok["loop_2d"] is True
    for bad, says in (({"vox": 1.0}, "vox: not a SLAM setting"), ({"loop_2d": 1}, "loop_2d: expected bool"),
                      ({"voxel": True}, "voxel: expected float"), ({"method": 3}, "method: expected str")):
        with pytest.raises(ValueError, match=says):
            slam.SlamConfig.for_scan_kind("3d", **bad)
