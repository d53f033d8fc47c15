"""The smoother's de-skew term: scans motion-compensated with a biased gyro are rotated by part
of the bias; the bias the odometry factors estimate corrects their yaw (pose_smoother, deskew)."""

import numpy as np
import pytest

from backend.algorithms import pose_smoother as ps
from backend.algorithms.geometry import wrap_angle
from tests.unit.test_pose_smoother import _chain

DEG = np.pi / 180


def _yaw_bias_left(est, truth):
    return float(np.rad2deg(np.mean(wrap_angle(est[:, 2] - truth[:, 2]))))


def test_deskew_term_removes_the_yaw_offset_of_the_bias():
    bias = 0.04 * DEG  # per increment, as the gyro integrates it over one scan period
    kappa = 0.5
    truth, z, cov, inc = _chain(seed=4, yaw_bias=bias, meas_sigma=(0.01, 0.003 * DEG))
    z = z.copy()
    z[:, 2] -= kappa * bias  # every scan de-skewed with the biased gyro: rotated by half the bias
    plain = ps.smooth(z, cov, inc, ps.odometry_covariances(inc), full=True)
    fixed = ps.smooth(z, cov, inc, ps.odometry_covariances(inc), full=True, deskew=kappa)
    # without the term the offset stays in the smoothed yaw; with it the bias explains it
    assert _yaw_bias_left(plain.poses, truth) == pytest.approx(-np.rad2deg(kappa * bias), rel=0.2)
    assert abs(_yaw_bias_left(fixed.poses, truth)) < 0.2 * np.rad2deg(kappa * bias)
    assert np.median(fixed.bias) == pytest.approx(bias, rel=0.2)
    # the bias's uncertainty reaches the yaw's covariance, which stays finite
    assert np.isfinite(fixed.covariances).all()


def test_deskew_zero_is_the_plain_smoother():
    _, z, cov, inc = _chain(seed=5, n=80)
    a = ps.smooth(z, cov, inc, ps.odometry_covariances(inc), full=True)
    b = ps.smooth(z, cov, inc, ps.odometry_covariances(inc), full=True, deskew=0.0)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.covariances, b.covariances)
