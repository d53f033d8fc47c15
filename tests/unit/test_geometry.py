import numpy as np
import pytest

from backend.algorithms import geometry as g
from backend.algorithms.ranges import mask_from_ranges, ranges_from_mask, scan_index, scan_number


def test_euler_roundtrip_and_convention():
    rng = np.random.default_rng(0)
    e = np.column_stack([rng.uniform(-3, 3, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(-3, 3, 100)])
    R = g.rot_from_euler(e[:, 0], e[:, 1], e[:, 2])
    np.testing.assert_allclose(R[7], g.rot_z(e[7, 2]) @ g.rot_y(e[7, 1]) @ g.rot_x(e[7, 0]), atol=1e-12)
    r, p, y = g.euler_from_rot(R)
    np.testing.assert_allclose(np.column_stack([r, p, y]), e, atol=1e-9)


def test_quaternion_roundtrip():
    R = g.rot_from_euler(0.3, -0.2, 2.9)
    q = g.quat_from_rot(R)
    assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(g.rot_from_quat(q), R, atol=1e-12)
    # A 90 degree yaw is (0, 0, sin 45, cos 45).
    np.testing.assert_allclose(g.quat_from_rot(g.rot_z(np.pi / 2)), [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)


def test_pose_matrix_inverse_relative():
    a = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    b = np.array([-1.0, 0.5, 2.0, -0.1, 0.0, 1.3])
    Ta, Tb = g.pose_to_matrix(a), g.pose_to_matrix(b)
    np.testing.assert_allclose(g.matrix_to_pose(Ta), a, atol=1e-12)
    np.testing.assert_allclose(g.invert(Ta) @ Ta, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(Ta @ g.relative(Ta, Tb), Tb, atol=1e-12)


def test_se2_compose_relative_inverse_pair():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([0.5, -1.0, -2.5])
    np.testing.assert_allclose(g.se2_relative(a, g.se2_compose(a, b)), b, atol=1e-12)
    np.testing.assert_allclose(g.matrix_to_se2(g.se2_to_matrix(a)), [1, 2, g.wrap_angle(3.0)], atol=1e-12)


def test_wrap_angle():
    np.testing.assert_allclose(g.wrap_angle([np.pi, -np.pi, 3 * np.pi / 2, 0.1]), [-np.pi, -np.pi, -np.pi / 2, 0.1])


def test_interpolate_poses_midpoint():
    t = np.array([0.0, 1.0])
    poses = np.array([[0, 0, 0, 0, 0, 0.0], [2, 0, 0, 0, 0, 1.0]])
    mid = g.interpolate_poses(0.5, t, poses)
    np.testing.assert_allclose(mid, [1, 0, 0, 0, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(g.interpolate_poses(5.0, t, poses), poses[1], atol=1e-12)


def test_scan_ranges_paper_example():
    assert scan_number(0) == 1 and scan_index(198) == 197
    valid = mask_from_ranges([(1, 197), (242, 924)], 924)
    assert valid.sum() == 197 + 683 and not valid[scan_index(198)] and valid[scan_index(242)]
    assert ranges_from_mask(~valid) == [(198, 241)]
    assert ranges_from_mask(valid) == [(1, 197), (242, 924)]
    with pytest.raises(ValueError, match="outside"):
        mask_from_ranges([(0, 3)], 10)
