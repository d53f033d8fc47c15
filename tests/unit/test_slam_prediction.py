"""SlamConfig.prediction: constant velocity for runs without odometry (bench_slam_kiss's `none` setting)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.algorithms import slam
from tests.unit.slam_world import make_scans, world_points


def _drive():
    rng = np.random.default_rng(3)
    W = world_points(rng, density=10)
    s = np.cumsum(np.r_[0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0])  # speeding up to 2 m per scan
    P = np.zeros((len(s), 6))
    P[:, 0], P[:, 1], P[:, 2], P[:, 5] = s - 10.0, -2.0, 0.5, 0.02 * np.arange(len(s))
    return P, make_scans(W, P, rng, keep=0.3)


def test_constant_velocity_tracks_a_drive_that_zero_motion_starts_lose():
    P, scans = _drive()
    no_odometry = np.repeat(P[:1], len(P), axis=0)  # every scan "starts" where the first did
    cv = slam.run_strategy(scans, no_odometry, "metascan-icp", slam.SlamConfig(prediction="constant-velocity"))
    err_cv = np.linalg.norm(cv.poses[:, :2] - P[:, :2], axis=1).max()
    assert err_cv < 0.05, err_cv
    # the same starts taken as odometry: each scan starts up to 2 m off, four times the 0.5 m limit
    zero = slam.run_strategy(scans, no_odometry, "metascan-icp", slam.SlamConfig())
    assert np.linalg.norm(zero.poses[:, :2] - P[:, :2], axis=1).max() > 0.5


def test_unknown_prediction_is_an_error_naming_it():
    with pytest.raises(ValueError, match="prediction"):
        slam.run_strategy([np.zeros((10, 3))], np.zeros((1, 6)), "metascan-icp", slam.SlamConfig(prediction="gps"))
