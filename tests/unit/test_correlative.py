"""Correlative scan matching (Olson 2009) on synthetic 2D laser lines."""

import numpy as np
import pytest
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import correlative as C
from backend.algorithms import geometry as g
from backend.algorithms import slam


def _scan(pose, seed=0, noise=0.01):
    segs, _ = S.rectangles_map()
    pts = S.ray_cast(np.asarray(pose, float), segs, n_beams=180, max_range=30.0)
    return pts + np.random.default_rng(seed).normal(0, noise, pts.shape)


def _rel(a, b):
    """Pose b in the frame of pose a, (x, y, yaw)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    d = np.asarray(b[:2]) - a[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], g.wrap_angle(b[2] - a[2])])


def test_grid_likelihood_is_one_on_the_model_and_falls_off_with_sigma():
    model = np.array([[0.0, 0.0], [2.0, 0.0]])
    grid = C.LikelihoodGrid(model, res=0.01, sigma=0.1, margin=1.0)
    assert grid.score(np.array([[0.0, 0.0]])) == pytest.approx(1.0)
    assert grid.score(np.array([[0.1, 0.1]])) == pytest.approx(np.exp(-0.5 * 2), abs=0.02)
    assert grid.score(np.array([[1.0, 0.5]])) < 1e-6
    assert grid.score(np.array([[50.0, 50.0]])) == 0.0  # outside the grid
    # The coarse grid is an upper bound of the fine cells it covers.
    f = grid.fine.reshape(grid.low.shape[0], grid.coarse, grid.low.shape[1], grid.coarse)
    np.testing.assert_array_equal(grid.low, f.max(axis=(1, 3)))


def test_match_recovers_a_turn_and_shift_far_outside_icp_reach():
    a, b = np.array([26.0, 26.0, 0.0]), np.array([26.3, 25.8, np.radians(22.0)])
    model, data = _scan(a), _scan(b, seed=1)
    truth = _rel(a, b)
    r = C.match(C.LikelihoodGrid(model), data, np.zeros(3), win_xy=0.5, win_yaw=30.0)
    assert abs(r.x - truth[0]) < 0.05 and abs(r.y - truth[1]) < 0.05, (r, truth)
    assert abs(np.degrees(g.wrap_angle(r.yaw - truth[2]))) < 0.5
    assert r.score > r.prior_score + 0.3


def test_match_keeps_the_prior_along_a_corridor():
    # Two long parallel walls: every shift along them scores the same; the prior is kept.
    xs = np.arange(-15, 15, 0.05)
    model = np.concatenate([np.column_stack([xs, np.full_like(xs, 1.5)]),
                            np.column_stack([xs, np.full_like(xs, -1.5)])])
    data = model[(model[:, 0] > -8) & (model[:, 0] < 8)] + [0.0, 0.12]  # 0.12 m off across
    r = C.match(C.LikelihoodGrid(model), data, np.array([0.2, 0.0, 0.0]), win_xy=0.5, win_yaw=10.0)
    assert r.x == pytest.approx(0.2, abs=1e-9)  # along: the prior
    assert r.y == pytest.approx(-0.12, abs=0.03)  # across: measured
    assert abs(np.degrees(r.yaw)) < 0.3


def _two_scans(truth, odo_yaw_error_deg):
    """The two scans (z = 0) taken at the 2D poses `truth`, and the 6-DoF start poses from an
    odometry whose second heading is off by `odo_yaw_error_deg`."""
    odo = truth.copy()
    odo[1, 2] += np.radians(odo_yaw_error_deg)
    scans = [np.column_stack([s, np.zeros(len(s))]) for s in (_scan(p, seed=k) for k, p in enumerate(truth))]
    init = np.zeros((2, 6))
    init[:, :2], init[:, 5] = odo[:, :2], odo[:, 2]
    return scans, init


def _turn_in_place():
    """A robot turning 40 deg in place whose odometry reports 25 deg too little: the truth, the
    two scans and the start poses."""
    truth = np.array([[26.0, 26.0, 0.0], [26.0, 26.0, np.radians(40.0)]])
    return (truth, *_two_scans(truth, -25.0))


def test_pairwise_icp_with_correlative_start_recovers_a_turn_the_odometry_got_wrong():
    # ICP alone stays off by the odometry's error.
    truth, scans, init = _turn_in_place()
    err = {}
    for on in (False, True):
        cfg = S.plain_2d(correlative=on)
        r = slam.run_strategy(scans, init, "pairwise-icp", cfg)
        err[on] = abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2])))
    assert err[False] > 5.0
    assert err[True] < 0.2, err


def test_the_2d_defaults_recover_that_turn_without_the_correlative_start():
    # the restart where ICP pairs too few points and the weak-match start in turns do it
    truth, scans, init = _turn_in_place()
    r = slam.run_strategy(scans, init, "pairwise-icp", slam.SlamConfig.for_scan_kind("2d"))
    assert abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2]))) < 0.2


def test_match_window_stretched_to_cover_a_second_pose():
    # The prediction is 45 deg off (a jump of the interpolated odometry); the window around
    # it alone misses the truth, stretched to cover "no motion" it finds it.
    a, b = np.array([26.0, 26.0, 0.0]), np.array([26.0, 26.0, np.radians(8.0)])
    model, data = _scan(a), _scan(b, seed=2)
    grid = C.LikelihoodGrid(model)
    bad = np.array([0.0, 0.0, np.radians(53.0)])
    alone = C.match(grid, data, bad, win_yaw=20.0)
    both = C.match(grid, data, bad, win_yaw=20.0, also=np.zeros(3))
    assert abs(np.degrees(alone.yaw) - 8.0) > 10.0
    assert abs(np.degrees(both.yaw) - 8.0) < 0.5, both
    assert both.score > alone.score


def test_min_gain_keeps_the_prediction_unless_the_matcher_fits_clearly_better():
    truth, scans, init = _turn_in_place()
    run = lambda **kw: slam.run_strategy(scans, init, "pairwise-icp", S.plain_2d(**kw))
    plain = run()
    np.testing.assert_allclose(run(correlative=True, csm_min_gain=1.0).poses, plain.poses, atol=1e-12)
    gated = run(correlative=True, csm_min_gain=0.05)  # 25 deg off: far more than 0.05 better
    assert abs(np.degrees(g.wrap_angle(gated.poses[1, 5] - truth[1, 2]))) < 0.2


def test_cover_prev_stretches_the_slam_window_over_the_previous_pose():
    # The odometry claims 45 deg more turn than the robot made (8 deg): only the window that
    # also covers "no motion" reaches the truth.
    truth = np.array([[26.0, 26.0, 0.0], [26.0, 26.0, np.radians(8.0)]])
    scans, init = _two_scans(truth, 45.0)
    err = {}
    for cover in (False, True):
        cfg = S.plain_2d(correlative=True, csm_cover_prev=cover)
        r = slam.run_strategy(scans, init, "pairwise-icp", cfg)
        err[cover] = abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2])))
    assert err[False] > 5.0, err
    assert err[True] < 0.2, err


def test_motion_prior_weight_is_a_gaussian_of_the_distance_from_the_prediction():
    assert C._prior_weight(None, 1.0, 1.0, 1.0) == 1.0
    w = C._prior_weight((0.1, np.radians(2.0)), np.array([0.1]), np.array([0.0]), np.array([np.radians(2.0)]))
    assert w[0] == pytest.approx(np.exp(-1.0))


def test_motion_prior_prefers_a_match_near_the_prediction_over_a_slightly_better_one_far_from_it():
    # The model holds the data's pattern twice, 0.4 m apart; the copy at the prediction lost
    # 15 % of its points, so without a prior the far copy scores higher and wins.
    rng = np.random.default_rng(3)
    pattern = rng.uniform(-2.0, 2.0, (120, 2))
    near = pattern[:102]
    far = pattern + [0.0, 0.4]
    model = np.vstack([near, far])
    grid = C.LikelihoodGrid(model, sigma=0.05)
    flat = C.match(grid, pattern, np.zeros(3), win_xy=0.5, win_yaw=5.0)
    assert flat.y == pytest.approx(0.4, abs=0.03), flat
    prior = C.match(grid, pattern, np.zeros(3), win_xy=0.5, win_yaw=5.0, prior_sigma=(0.1, np.radians(5.0)))
    assert abs(prior.x) < 0.03 and abs(prior.y) < 0.03, prior
    assert prior.score < flat.score


def test_slam_motion_sigma_grows_with_the_odometry_increment():
    cfg = S.plain_2d(csm_prior_xy=(0.05, 0.2), csm_prior_yaw=(1.0, 0.2))
    inc = g.pose_to_matrix([0.5, 0.0, 0.0, 0.0, 0.0, np.radians(30.0)])
    sxy, syaw = slam._motion_sigma(cfg, inc)
    assert sxy == pytest.approx(0.05 + 0.2 * 0.5)
    assert np.degrees(syaw) == pytest.approx(1.0 + 0.2 * 30.0)
    assert slam._motion_sigma(S.plain_2d(), inc) is None


def test_slam_motion_prior_keeps_a_turn_the_odometry_reports():
    # A tight prior (1 deg) keeps the odometry's 25 deg error against the matcher; a prior
    # that grows with the turn (15 deg turned -> 1 + 2 * 15 deg) lets the matcher fix it.
    truth, scans, init = _turn_in_place()
    err = {}
    for k, yaw in (("tight", (1.0, 0.0)), ("proportional", (1.0, 2.0))):
        cfg = S.plain_2d(correlative=True, csm_prior_xy=(0.05, 0.2), csm_prior_yaw=yaw)
        r = slam.run_strategy(scans, init, "pairwise-icp", cfg)
        err[k] = abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2])))
    assert err["tight"] > 5.0, err
    assert err["proportional"] < 0.2, err


def test_recover_yaw_retries_a_failed_icp_from_a_wide_correlative_search():
    # The odometry reports the turn 60 deg wrong: ICP from it pairs too few
    # points and keeps the prediction; the wide search (no prior) finds the truth.
    truth = np.array([[26.0, 26.0, 0.0], [26.2, 26.0, np.radians(10.0)]])
    scans, init = _two_scans(truth, 60.0)
    out = {}
    for rec in (0.0, 90.0):
        cfg = S.plain_2d(recover_yaw=rec)
        r = slam.run_strategy(scans, init, "pairwise-icp", cfg)
        out[rec] = (bool(r.icp_stats["fallback"][1]), abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2]))))
    assert out[0.0] == (True, pytest.approx(60.0)), out
    assert not out[90.0][0] and out[90.0][1] < 0.2, out
