"""Pairwise ICP in turns: several starts chosen by fitness, the odometry consistency gate, nodes
in turns in place (SlamConfig.hyp_*, in_place_turn) and translation-only ICP."""

import numpy as np
import pytest
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import geometry as g
from backend.algorithms import slam
from backend.algorithms.icp import IcpResult, build_tree, icp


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
    run = lambda **kw: slam.run_strategy(scans, init, "pairwise-icp", slam.SlamConfig.for_scan_kind("2d", **kw))
    plain, hyp = run(), run(hyp_min_turn=2.0)
    assert _yaw_err(plain, truth) > 5.0
    assert _yaw_err(hyp, truth) < 0.2
    assert hyp.icp_stats["hyp_used"][1] and hyp.icp_stats["hyp_switch"][1]
    # Below the turn threshold (15 deg of odometry turn) the hypotheses are not tried.
    assert _yaw_err(run(hyp_min_turn=20.0), truth) > 5.0


def test_ties_keep_the_odometry_start():
    _truth, scans, init = _turn(0.0)
    run = lambda **kw: slam.run_strategy(scans, init, "pairwise-icp", slam.SlamConfig.for_scan_kind("2d", **kw))
    plain, hyp = run(), run(hyp_min_turn=2.0, hyp_yaw_steps=(-1.0, 1.0))
    np.testing.assert_allclose(hyp.poses, plain.poses, atol=1e-12)
    assert not hyp.icp_stats["hyp_switch"][1]


def _room(kind):
    if kind == "circle":  # heading unobservable: every turn fits the same
        a = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        pts = 4.0 * np.column_stack([np.cos(a), np.sin(a)])
    else:
        pts = S.ray_cast(np.array([26.0, 26.0, 0.0]), S.rectangles_map()[0], n_beams=720)
    return np.column_stack([pts, np.zeros(len(pts))])


def _fake(T, src, tree):
    d, _ = tree.query(src @ T[:3, :3].T + T[:3, 3], distance_upper_bound=0.1)
    return IcpResult(T, 1, int(np.sum(d < np.inf)), 0.0, 0.0, True)


@pytest.mark.parametrize("room, gated", [("circle", True), ("rectangles", False)])
def test_gate_drops_a_heading_far_from_the_odometry_unless_it_fits_clearly_better(room, gated):
    # The data is the model turned by 10 deg in place; the "match" says 10 deg, the prediction 0.
    model = _room(room)
    turn = g.pose_to_matrix([0, 0, 0, 0, 0, np.radians(10.0)])
    src = model @ turn[:3, :3]  # points seen from a robot turned by 10 deg
    tree = build_tree(model)
    init = np.eye(4)
    res0 = _fake(turn, src, tree)
    cfg = slam.SlamConfig.for_scan_kind("2d", hyp_min_turn=2.0, hyp_win_yaw=0.0, hyp_gate_sigma=(1.0, 0.2))
    out = slam._hypotheses(src, tree, None, None, init, res0, cfg, odo_turn=0.0)
    yaw = np.degrees(np.arctan2(out.transform[1, 0], out.transform[0, 0]))
    if gated:  # no better fit than the odometry's heading: the heading is held
        assert abs(yaw) < 0.01
    else:  # the odometry's heading fits badly: the 10 deg match stays
        assert abs(yaw - 10.0) < 0.01
    off = slam.SlamConfig.for_scan_kind("2d", hyp_min_turn=2.0, hyp_win_yaw=0.0)
    assert slam._hypotheses(src, tree, None, None, init, res0, off, odo_turn=0.0) is res0


def test_nodes_in_a_turn_in_place():
    truth = np.array([[26.0, 26.0, np.radians(4.0 * k)] for k in range(6)])  # 20 deg in 4 deg steps
    scans, init = [_scan(p, seed=k) for k, p in enumerate(truth)], _start_poses(truth)
    run = lambda **kw: slam.run_strategy(scans, init, "pairwise-icp", slam.SlamConfig.for_scan_kind("2d", **kw))
    assert list(run().nodes) == [0]
    assert list(run(in_place_turn=np.radians(10.0)).nodes) == [0, 3]
    assert list(run(in_place_turn=np.radians(10.0), in_place_move=0.0).nodes) == [0]  # "in place" needs < 0 m


def test_translation_only_icp_keeps_the_rotation():
    model = _room("rectangles")
    T = g.pose_to_matrix([0.1, -0.05, 0, 0, 0, np.radians(3.0)])
    src = (model - T[:3, 3]) @ T[:3, :3]  # model = T(src)
    init = g.pose_to_matrix([0, 0, 0, 0, 0, np.radians(3.0)])
    r = icp(src, model, init=init, max_dist=0.3, max_iter=50, tol=1e-9, translation_only=True)
    np.testing.assert_allclose(r.transform[:3, :3], init[:3, :3], atol=1e-12)
    np.testing.assert_allclose(r.transform[:2, 3], T[:2, 3], atol=1e-3)
    r0 = icp(src, model, init=np.eye(4), max_dist=0.3, max_iter=50, tol=1e-9, translation_only=True)
    np.testing.assert_allclose(r0.transform[:3, :3], np.eye(3), atol=1e-12)
    with pytest.raises(ValueError):
        icp(src, model, method="plane", translation_only=True)


def _narrow(pose, seed=0, half_fov=45.0):
    """A scan seeing only +-half_fov deg ahead."""
    s = _scan(pose, seed=seed, n_beams=1440)
    return s[np.abs(np.degrees(np.arctan2(s[:, 1], s[:, 0]))) <= half_fov]


def test_a_weak_match_makes_the_previous_scan_a_node_and_matches_against_it():
    # 90 deg field of view, 24 deg per scan: scan 2 sees 47 % of node 0's view, 73 % of scan 1's.
    truth = np.array([[26.0, 26.0, np.radians(24.0 * k)] for k in range(3)])
    scans, init = [_narrow(p, seed=k) for k, p in enumerate(truth)], _start_poses(truth)
    run = lambda **kw: slam.run_strategy(scans, init, "pairwise-icp", slam.SlamConfig.for_scan_kind("2d", **kw))
    plain, weak = run(), run(node_prev_on_weak=0.6)
    assert list(plain.nodes) == [0, 2]
    assert list(weak.nodes) == [0, 1]  # scan 2 is 24 deg from its new node: rides on it
    assert weak.icp_stats["weak_prev"][2] and not weak.icp_stats["weak_prev"][1]
    assert weak.icp_stats["pairs"][2] > plain.icp_stats["pairs"][2]
    assert abs(np.degrees(g.wrap_angle(weak.poses[2, 5] - truth[2, 2]))) < 0.2
    # Above the threshold nothing changes.
    np.testing.assert_allclose(run(node_prev_on_weak=0.3).poses, plain.poses, atol=1e-12)
