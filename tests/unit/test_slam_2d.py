"""2D pairwise ICP helpers on synthetic laser lines: yaw-seeded starts, remapped corridors."""

import numpy as np
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import geometry as g
from backend.algorithms import slam


def _scans(poses, seed=0):
    rng = np.random.default_rng(seed)
    segs, _ = S.rectangles_map()
    out = []
    for p in poses:
        pts = S.ray_cast(np.asarray(p, float), segs, n_beams=180, max_range=30.0)
        pts = pts + rng.normal(0, 0.01, pts.shape)
        out.append(np.column_stack([pts, np.zeros(len(pts))]))
    return out


def _poses6(p3):
    p3 = np.asarray(p3, float)
    out = np.zeros((len(p3), 6))
    out[:, 0], out[:, 1], out[:, 5] = p3[:, 0], p3[:, 1], p3[:, 2]
    return out


def test_yaw_seeds_recover_a_turn_the_odometry_got_wrong():
    # A robot turning in place at a street corner; the odometry reports 25 deg too little.
    truth = np.array([[26.0, 26.0, 0.0], [26.0, 26.0, np.radians(40.0)]])
    odo = truth.copy()
    odo[1, 2] -= np.radians(25.0)
    scans = _scans(truth)
    cfg = S.plain_2d(yaw_seeds=())
    plain = slam.run_strategy(scans, _poses6(odo), "pairwise-icp", cfg)
    seeded = slam.run_strategy(scans, _poses6(odo), "pairwise-icp",
                               S.plain_2d(yaw_seeds=(-30, -20, -10, 10, 20, 30)))
    err = lambda r: abs(np.degrees(g.wrap_angle(r.poses[1, 5] - truth[1, 2])))
    assert err(plain) > 5.0  # the distance limit cannot pull 25 deg back
    assert err(seeded) < 0.2, err(seeded)


def test_yaw_seeds_keep_a_good_odometry_start():
    # Along a street with exact odometry no turned start wins: the result is the unseeded one.
    truth = S.loop_path(step=1.5)[:12]
    scans = _scans(truth, seed=1)
    runs = [slam.run_strategy(scans, _poses6(truth), "pairwise-icp",
                              S.plain_2d(yaw_seeds=seeds, min_move=0.0, min_turn=0.0))
            for seeds in [(), (-30, -20, -10, 10, 20, 30)]]
    np.testing.assert_allclose(runs[1].poses, runs[0].poses, atol=1e-9)
    assert np.degrees(np.abs(g.wrap_angle(runs[1].poses[:, 5] - truth[:, 2]))).max() < 0.3
