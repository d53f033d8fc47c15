"""The 2D model scan as a dense polyline (`icp.densify_line`, `SlamConfig.model_densify`)."""

import numpy as np
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import geometry as g
from backend.algorithms import slam
from backend.algorithms.icp import densify_line


def test_densify_adds_points_along_short_segments_only():
    p = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.05, 0.0]])
    d = densify_line(p, 0.02, 0.3)
    np.testing.assert_array_equal(d[:4], p)  # the beams first, in order
    new = d[4:]
    # 0.1 m segment: 4 inner points at 0.02 m; 0.9 m gap: none; 0.05 m: 2 inner points.
    assert len(new) == 4 + 2
    np.testing.assert_allclose(new[:4, 0], [0.02, 0.04, 0.06, 0.08])
    np.testing.assert_allclose(new[4:, 1], [0.05 / 3, 0.1 / 3])
    assert np.all((new[:, 0] < 0.1 + 1e-12) | (new[:, 0] == 1.0))  # nothing across the gap
    np.testing.assert_array_equal(densify_line(p, 0.0, 0.3), p)


def _scan(pose, seed):
    segs, _ = S.rectangles_map()
    pts = S.ray_cast(np.asarray(pose, float), segs, n_beams=360, max_range=30.0)
    pts = pts + np.random.default_rng(seed).normal(0, 0.005, pts.shape)
    return np.column_stack([pts, np.zeros(len(pts))])


def test_dense_model_removes_the_pull_of_whole_beam_steps_in_a_turn_in_place():
    # 1-deg beams; the robot turns 2.5 deg in place, the odometry says 2.0. Point-to-point
    # against the beams is drawn to a whole number of beam steps; against the polyline not.
    truth = np.array([[26.0, 26.0, 0.0], [26.0, 26.0, np.radians(2.5)]])
    scans = [_scan(p, k) for k, p in enumerate(truth)]
    init = np.zeros((2, 6))
    init[:, :2], init[:, 5] = truth[:, :2], truth[:, 2]
    init[1, 5] -= np.radians(0.5)
    err = {}
    for step in (0.0, 0.01):
        cfg = slam.SlamConfig.for_scan_kind("2d", model_densify=step, voxel=0.0)
        r = slam.run_strategy(scans, init, "pairwise-icp", cfg)
        err[step] = abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2])))
    assert err[0.0] > 0.2, err
    assert err[0.01] < 0.1, err
