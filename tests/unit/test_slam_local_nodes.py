"""Pairwise ICP against the last few graph nodes (`SlamConfig.local_nodes`)."""

import numpy as np
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import slam


def _robot_frame(world_xy, pose):
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = world_xy - pose[:2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], np.zeros(len(d))])


def test_local_nodes_constrain_the_axis_the_last_node_leaves_free():
    # A long wall (y = 1) and a cross wall (x = 3). Node 0 sees both, node 1 only the long
    # wall, scan 2 both again; the odometry puts scan 2 0.15 m too far along the wall.
    # Against node 1 alone nothing fixes the along-wall position; node 0's cross wall does.
    xs = np.arange(-20.0, 20.0, 0.05)
    wall_a = np.column_stack([xs, np.ones_like(xs)])
    ys = np.arange(-2.0, 1.0, 0.05)
    wall_b = np.column_stack([np.full_like(ys, 3.0), ys])
    truth = np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [1.2, 0.0, 0.0]])
    seen = [np.vstack([wall_a, wall_b]), wall_a, np.vstack([wall_a[(xs > -5) & (xs < 2.9)], wall_b])]
    scans = [_robot_frame(w, p) for w, p in zip(seen, truth)]
    init = np.zeros((3, 6))
    init[:, :2], init[:, 5] = truth[:, :2], truth[:, 2]
    init[2, 0] += 0.15
    err = {}
    for k in (1, 2):
        r = slam.run_strategy(scans, init, "pairwise-icp", S.plain_2d(local_nodes=k))
        assert len(r.nodes) == 3
        err[k] = abs(r.poses[2, 0] - truth[2, 0])
    assert err[1] > 0.1, err
    assert err[2] < 0.05, err


def test_one_local_node_is_the_last_node_only():
    # local_nodes=1 is the pairwise model of the paper: identical poses to the default.
    xs = np.arange(-5.0, 5.0, 0.05)
    world = np.vstack([np.column_stack([xs, np.full_like(xs, 2.0)]), np.column_stack([np.full_like(xs, 4.0), xs])])
    truth = np.array([[0.0, 0.0, 0.0], [0.4, 0.1, 0.05], [0.9, 0.1, 0.1], [1.5, 0.2, 0.1]])
    scans = [_robot_frame(world, p) for p in truth]
    init = np.zeros((4, 6))
    init[:, :2], init[:, 5] = truth[:, :2] + 0.05, truth[:, 2]
    a = slam.run_strategy(scans, init, "pairwise-icp", S.plain_2d())
    b = slam.run_strategy(scans, init, "pairwise-icp", S.plain_2d(local_nodes=1))
    np.testing.assert_array_equal(a.poses, b.poses)


def test_node_min_overlap_starts_a_node_where_the_scan_sees_little_of_the_last_node():
    # Scans 0 and 1 see the same two walls; scan 2 sees one of them and a new one (half of its
    # points unpaired). Distance and turn thresholds never trigger here.
    xs = np.arange(-3.0, 3.0, 0.05)
    wall_a = np.column_stack([xs, np.full_like(xs, 2.0)])
    wall_b = np.column_stack([np.full_like(xs, 4.0), xs])
    wall_c = np.column_stack([np.full_like(xs, -4.0), xs])
    truth = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]])
    seen = [np.vstack([wall_a, wall_b]), np.vstack([wall_a, wall_b]), np.vstack([wall_a, wall_c])]
    scans = [_robot_frame(w, p) for w, p in zip(seen, truth)]
    init = np.zeros((3, 6))
    init[:, :2] = truth[:, :2]
    nodes = {}
    for ov in (0.0, 0.8):
        cfg = S.plain_2d(min_move=100.0, min_turn=100.0, node_min_overlap=ov)
        nodes[ov] = slam.run_strategy(scans, init, "pairwise-icp", cfg).nodes.tolist()
    assert nodes[0.0] == [0]
    assert nodes[0.8] == [0, 2]
