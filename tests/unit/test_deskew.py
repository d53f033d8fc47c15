"""Deskewing 2D scans for the robot's turn during the laser sweep (icp.deskew_turn, slam.turn_rates)."""

import numpy as np
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import geometry as g
from backend.algorithms import slam
from backend.algorithms.icp import densify_line, deskew_turn, icp

WALLS = (-4.0, 6.0, -3.0, 5.0)  # a rectangular room x0, x1, y0, y1 (robot at the origin, off centre)


def _range(theta):
    c, s = np.cos(theta), np.sin(theta)
    x0, x1, y0, y1 = WALLS
    with np.errstate(divide="ignore"):
        t = [x1 / c if c > 0 else x0 / c if c < 0 else np.inf, y1 / s if s > 0 else y0 / s if s < 0 else np.inf]
    return min(t)


def _sweep(h0, turn, n=180):
    """A 180-beam scan (1 deg, from -90 deg) taken while the heading went from h0 to h0 + turn;
    points at the nominal bearings (the skewed scan a laser reports)."""
    phi = np.radians(-90.0 + np.arange(n))
    f = np.arange(n) / n
    r = np.array([_range(h0 + turn * fk + p) for fk, p in zip(f, phi)])
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), np.zeros(n)])


def test_deskew_turn_gives_the_scan_from_the_mid_sweep_pose():
    turn = np.radians(2.0)
    skewed = _sweep(0.0, turn)
    out = deskew_turn(skewed, turn)
    # Each beam's point in the frame of the pose at mid-sweep (heading turn / 2): the world point
    # of beam k (heading turn * k / n) rotated back by turn / 2.
    phi = np.radians(-90.0 + np.arange(180))
    hk = turn * np.arange(180) / 180 + phi - turn / 2
    r = np.hypot(skewed[:, 0], skewed[:, 1])
    truth = np.column_stack([r * np.cos(hk), r * np.sin(hk)])
    np.testing.assert_allclose(out[:, :2], truth, atol=2e-3 * r.max() * np.radians(1.0) + 1e-9)
    np.testing.assert_allclose(deskew_turn(skewed, 0.0), skewed)


def test_skewed_scans_match_to_a_smaller_turn_and_deskewed_ones_do_not():
    # Turning 30 deg at 60 deg/s with a 13 ms sweep: 0.8 deg of turn per sweep.
    h1, per_sweep = np.radians(30.0), np.radians(0.8)
    a, b = _sweep(0.0, per_sweep), _sweep(h1, per_sweep)
    err = {}
    for name, (pa, pb) in {"skewed": (a, b), "deskewed": (deskew_turn(a, per_sweep), deskew_turn(b, per_sweep))}.items():
        model = densify_line(pa, 0.01, 0.5)
        init = g.pose_to_matrix([0, 0, 0, 0, 0, h1])
        r = icp(pb, model, init=init, max_dist=0.1, max_iter=100, tol=1e-10)
        err[name] = np.degrees(np.arctan2(r.transform[1, 0], r.transform[0, 0]) - h1)
    assert err["skewed"] < -0.05, err  # about -30 * 0.8 / 180 = -0.13 deg
    assert abs(err["deskewed"]) < 0.02, err


def test_turn_rates_from_neighbouring_headings():
    t = np.array([0.0, 0.1, 0.2, 0.3, 5.0, 4.9])  # a gap, then a record stamped before its predecessor
    yaw = np.radians([0.0, 1.0, 2.0, 3.0, 90.0, 91.0])
    poses = np.zeros((6, 6))
    poses[:, 5] = yaw
    w = np.degrees(slam.turn_rates(poses, t))
    np.testing.assert_allclose(w[:4], [10.0, 10.0, 10.0, 10.0])
    assert w[4] == 0.0 and w[5] == 0.0  # neither neighbour usable


def test_without_timestamps_the_deskew_is_skipped_and_says_so():
    # the 2D defaults deskew; a caller with no stamps gets the scans as they are, and the reason
    scans = [_sweep(np.radians(h), np.radians(60.0) * 0.0133) for h in (0.0, 30.0)]
    poses = np.zeros((2, 6))
    poses[1, 5] = np.radians(30.0)
    r = slam.run_strategy(scans, poses, "pairwise-icp", S.plain_2d(deskew_sweep=0.0133))
    assert r.notes == ["deskew skipped: the scans have no timestamps to time the sweep"]
    np.testing.assert_allclose(r.poses, slam.run_strategy(scans, poses, "pairwise-icp", S.plain_2d()).poses,
                               atol=1e-12)


def test_turn_rates_above_the_limit_leave_the_scan_as_it_is():
    scans = [_sweep(np.radians(h), 0.0) for h in (0.0, 30.0, 60.0)]
    poses = np.zeros((3, 6))
    poses[:, 5] = np.radians([0.0, 30.0, 60.0])
    t = np.array([0.0, 0.01, 0.02])  # 3000 deg/s: a timing artefact
    run = lambda **kw: slam.run_strategy(scans, poses, "pairwise-icp", S.plain_2d(**kw),
                                         timestamps=t)
    plain = run()
    np.testing.assert_allclose(run(deskew_sweep=0.0133, deskew_max_rate=100.0).poses, plain.poses, atol=1e-12)
    assert not np.allclose(run(deskew_sweep=0.0133).poses, plain.poses, atol=1e-6)


def test_stamps_that_go_back_skip_the_deskew_and_say_so():
    scans = [_sweep(np.radians(h), np.radians(60.0) * 0.0133) for h in (0.0, 30.0, 60.0)]
    poses = np.zeros((3, 6))
    poses[:, 5] = np.radians([0.0, 30.0, 60.0])
    run = lambda t, **kw: slam.run_strategy(scans, poses, "pairwise-icp", S.plain_2d(**kw),
                                            timestamps=np.array(t))
    plain = run([0.0, 0.5, 1.0])
    ordered = run([0.0, 0.5, 1.0], deskew_sweep=0.0133, deskew_fixed_period=True)
    assert not np.allclose(ordered.poses, plain.poses, atol=1e-6) and ordered.notes == []
    back = run([0.0, 1.0, 0.5], deskew_sweep=0.0133, deskew_fixed_period=True)
    np.testing.assert_allclose(back.poses, plain.poses, atol=1e-12)
    assert back.notes == [("deskew skipped: 1 of 2 timestamps go back in processing order, so they do not "
                          "time the scans")]


def test_turn_rates_over_the_median_period_for_bunched_stamps():
    t = np.array([0.0, 0.001, 0.2, 0.201, 0.4, 0.401])  # stamps in bursts 1 ms apart; mean step 0.0802 s
    poses = np.zeros((6, 6))
    poses[:, 5] = np.radians(np.arange(6) * 2.0)  # 2 deg per scan
    w = np.degrees(slam.turn_rates(poses, t, fixed_period=True))
    np.testing.assert_allclose(w, 2.0 / 0.0802)
    assert not np.allclose(np.degrees(slam.turn_rates(poses, t)), 2.0 / 0.0802)


def test_a_negative_sweep_deskews_a_laser_sweeping_the_other_way():
    # A laser sweeping from +90 to -90 deg while the robot turns left at 60 deg/s records what a
    # -90 -> +90 sweep records with the turn reversed.
    per_sweep = np.radians(60.0) * 0.0133
    truth = np.radians([0.0, 30.0, 60.0])
    scans = [_sweep(h, -per_sweep) for h in truth]
    poses = np.zeros((3, 6))
    poses[:, 5] = truth
    t = np.array([0.0, 0.5, 1.0])
    err = {}
    for sweep in (0.0133, 0.0, -0.0133):
        cfg = S.plain_2d(model_densify=0.01, min_turn=np.radians(20.0), deskew_sweep=sweep)
        r = slam.run_strategy(scans, poses, "pairwise-icp", cfg, timestamps=t)
        err[sweep] = np.degrees(r.poses[2, 5] - truth[2])
    # Skewed the other way, the 60 deg (two node matches) come out too large (0.27 deg by the skew
    # alone; the source voxel reduction adds its own ~0.1 deg here); deskewing with the wrong
    # sweep direction doubles the skew, the right one removes it.
    assert err[0.0133] > err[0.0] > 0.1, err
    assert abs(err[-0.0133]) < err[0.0] / 1.5, err
