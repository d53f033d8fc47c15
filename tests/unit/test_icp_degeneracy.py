"""Solution remapping (Zhang, Kaess & Singh 2016) in point-to-line ICP on synthetic 2D scans."""

import numpy as np
import pytest
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import geometry as g
from backend.algorithms import icp

CORRIDOR = np.array([[-40.0, -1.5, 40.0, -1.5], [-40.0, 1.5, 40.0, 1.5]])  # two walls along x
ROOM = np.array([[-6.0, -4.0, 6.0, -4.0], [6.0, -4.0, 6.0, 4.0], [6.0, 4.0, -6.0, 4.0], [-6.0, 4.0, -6.0, -4.0]])


def _scan(segs, pose, rng, noise=0.01):
    pts = S.ray_cast(np.asarray(pose, float), segs, n_beams=360, max_range=30.0)
    pts = pts + rng.normal(0, noise, pts.shape)
    return np.column_stack([pts, np.zeros(len(pts))])


def _pair(segs, seed):
    rng = np.random.default_rng(seed)
    true = [0.3, 0.05, np.radians(1.0)]  # scan 1 relative to scan 0 (x along the corridor)
    tgt, src = _scan(segs, [0, 0, 0], rng), _scan(segs, true, rng)
    T_true = g.pose_to_matrix([true[0], true[1], 0, 0, 0, true[2]])
    # The odometry guess: 4 cm short along x, 6 cm and 1.5 deg off across/in heading.
    init = g.pose_to_matrix([0.26, 0.11, 0, 0, 0, np.radians(-0.5)])
    return src, tgt, T_true, init


def _run(src, tgt, init, degeneracy):
    r = icp.icp(src, tgt, init=init, max_dist=0.5, max_iter=60, tol=1e-8, method="plane", degeneracy=degeneracy)
    return r


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_corridor_axis_keeps_the_odometry_and_the_rest_is_matched(seed):
    src, tgt, T_true, init = _pair(CORRIDOR, seed)
    r = _run(src, tgt, init, degeneracy=0.02)
    assert r.degenerate == 1
    T = r.transform
    # Along the corridor: the guess, to the small coupling of the rotated eigenvector.
    assert abs(T[0, 3] - init[0, 3]) < 5e-3, T[0, 3]
    # Across it and in heading: the walls decide, as without remapping.
    assert abs(T[1, 3] - T_true[1, 3]) < 5e-3
    assert abs(np.arctan2(T[1, 0], T[0, 0]) - np.radians(1.0)) < np.radians(0.05)


def test_remapping_leaves_a_well_constrained_room_alone():
    src, tgt, T_true, init = _pair(ROOM, 3)
    plain = _run(src, tgt, init, degeneracy=0.0)
    remap = _run(src, tgt, init, degeneracy=0.02)
    assert remap.degenerate == 0
    np.testing.assert_allclose(remap.transform, plain.transform, atol=1e-9)
    E = np.linalg.solve(T_true, remap.transform)
    assert np.linalg.norm(E[:2, 3]) < 5e-3 and g.rotation_angle(E[:3, :3]) < np.radians(0.05)


def test_without_remapping_the_corridor_axis_is_free():
    # The same pair without remapping: the axis moves away from the guess (the noise decides
    # it), so the test above is not passing by ICP simply not moving along x.
    moved = []
    for seed in range(3):
        src, tgt, _, init = _pair(CORRIDOR, seed)
        r = _run(src, tgt, init, degeneracy=0.0)
        assert r.degenerate == 0
        moved.append(abs(r.transform[0, 3] - init[0, 3]))
    assert max(moved) > 5e-3, moved
