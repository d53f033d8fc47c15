import numpy as np

from backend.algorithms import baselines
from backend.algorithms.trajectory import Trajectory


def test_gps_heading_from_successive_fixes_and_interpolated_position():
    t = np.arange(10.0)
    xy = np.c_[np.arange(10.0), np.arange(10.0)]  # north-east at 45 degrees
    q = np.ones(10, np.int8)
    q[4] = 0  # a fix without a solution is ignored
    xy[4] = np.nan
    tr = baselines.gps_trajectory(t, xy, q, np.array([2.5, 4.0, 7.25]))
    np.testing.assert_allclose(tr.poses[:, :2], [[2.5, 2.5], [4.0, 4.0], [7.25, 7.25]])
    np.testing.assert_allclose(tr.poses[:, 5], np.pi / 4)
    assert tr.name == "gps" and list(tr.indices) == [0, 1, 2]


def test_gps_standing_robot_keeps_heading():
    t = np.arange(6.0)
    xy = np.array([[0, 0], [1, 0], [2, 0], [2.05, 0.02], [2.1, -0.02], [2.1, 1.0]], float)
    tr = baselines.gps_trajectory(t, xy, np.ones(6), np.array([0.5, 3.0]), min_move=0.5)
    assert abs(tr.poses[0, 5]) < 1e-9  # heading east while driving
    assert np.all(np.abs(tr.poses[:, 5]) < np.pi / 2)  # jitter while standing does not flip it


def test_odometry_stream_interpolated_at_scan_times():
    s = Trajectory(np.array([0.0, 1.0, 2.0]), np.array([[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0.2], [2, 0, 0, 0, 0, 0.4]]))
    tr = baselines.stream_at_scans(s, np.array([0.5, 1.5]), "odometry")
    np.testing.assert_allclose(tr.poses[:, 0], [0.5, 1.5])
    np.testing.assert_allclose(tr.poses[:, 5], [0.1, 0.3], atol=1e-12)
