import numpy as np

from backend.algorithms import map_icp as mi
from backend.algorithms.geometry import invert, pose_to_matrix, transform_points


def _world():
    # two buildings forming an L-shaped street corner
    segs = np.array([[0, 5, 20, 5], [20, 5, 20, 25], [-5, -5, -5, 25], [-5, -5, 15, -5]], float)
    ids = np.array([0, 0, 1, 1])
    return segs, ids


def test_map_icp_recovers_a_perturbed_pose_and_compare_scores_it():
    segs, ids = _world()
    cfg = mi.MapIcpConfig(voxel=0.2)
    walls = mi.map_points(segs, ids, np.array([8.0, 12.0]), cfg)
    walls = walls[(walls[:, 2] > 0) & (walls[:, 2] < 7)]  # what a scanner on the ground sees
    true = np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.3])
    scan = transform_points(invert(pose_to_matrix(true)), walls)  # robot frame
    start = true + [0.4, -0.3, 0.0, 0.0, 0.0, np.deg2rad(2.0)]
    res = mi.map_icp([scan], start[None], segs, ids, np.array([8.0, 12.0]), cfg)
    assert res.covered[0]
    assert np.hypot(*(res.poses[0, :2] - true[:2])) < 0.03 and abs(res.poses[0, 5] - 0.3) < np.deg2rad(0.2)
    s = mi.compare(np.array([[5.0, 0.0, 0.3]]), res.poses)
    assert s["n"] == 1 and s["sigma_m"] < 0.03
    far = start.copy()
    far[:2] += 300  # nothing mapped there: not covered, not registered
    res2 = mi.metascan_map_icp([scan], far[None], segs, ids, None, cfg)
    assert not res2.covered[0] and np.isnan(res2.poses[0]).all()
    assert mi.compare(np.zeros((1, 3)), res2.poses)["n"] == 0
