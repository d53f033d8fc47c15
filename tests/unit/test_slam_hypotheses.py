"""Pairwise ICP in turns: the odometry start and a correlative start, chosen by fitness
(SlamConfig.hyp_*)."""

import numpy as np
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import geometry as g
from backend.algorithms import slam


def _scan(pose, seed=0, noise=0.01, n_beams=180):
    segs, _ = S.rectangles_map()
    pts = S.ray_cast(np.asarray(pose, float), segs, n_beams=n_beams, max_range=30.0)
    pts = pts + np.random.default_rng(seed).normal(0, noise, pts.shape)
    return np.column_stack([pts, np.zeros(len(pts))])


def _start_poses(poses_2d):
    init = np.zeros((len(poses_2d), 6))
    init[:, :2], init[:, 5] = poses_2d[:, :2], poses_2d[:, 2]
    return init


def _turn(odo_yaw_error_deg):
    """A 40 deg turn in place; the odometry's second heading is off by odo_yaw_error_deg."""
    truth = np.array([[26.0, 26.0, 0.0], [26.0, 26.0, np.radians(40.0)]])
    odo = truth.copy()
    odo[1, 2] += np.radians(odo_yaw_error_deg)
    return truth, [_scan(p, seed=k) for k, p in enumerate(truth)], _start_poses(odo)


def _yaw_err(r, truth):
    return abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2])))


def test_the_correlative_start_wins_by_fitness_where_the_odometry_start_fails():
    truth, scans, init = _turn(-25.0)
    run = lambda **kw: slam.run_strategy(scans, init, "pairwise-icp", S.plain_2d(**kw))
    plain, hyp = run(), run(hyp_min_turn=2.0)
    assert _yaw_err(plain, truth) > 5.0
    assert _yaw_err(hyp, truth) < 0.2
    assert hyp.icp_stats["hyp_used"][1] and hyp.icp_stats["hyp_switch"][1]
    # Below the turn threshold (15 deg of odometry turn) the hypotheses are not tried.
    assert _yaw_err(run(hyp_min_turn=20.0), truth) > 5.0


def test_ties_keep_the_odometry_start():
    _truth, scans, init = _turn(0.0)
    run = lambda **kw: slam.run_strategy(scans, init, "pairwise-icp", S.plain_2d(**kw))
    plain, hyp = run(), run(hyp_min_turn=2.0)
    np.testing.assert_allclose(hyp.poses, plain.poses, atol=1e-12)
    assert not hyp.icp_stats["hyp_switch"][1]
