import numpy as np
import pytest

from backend.algorithms import mcl
from backend.algorithms import pose_smoother as ps
from backend.algorithms.geometry import se2_compose, wrap_angle

DEG = np.pi / 180


def _chain(seed=0, n=300, meas_sigma=(0.05, 0.05 * DEG), yaw_bias=0.03 * DEG, odo_sigma=(0.002, 0.005 * DEG)):
    """A curved path, absolute measurements with white noise, odometry with a gyro bias."""
    rng = np.random.default_rng(seed)
    true_inc = np.column_stack([np.full(n - 1, 1.4), np.zeros(n - 1), 0.02 * np.sin(np.arange(n - 1) / 15)])
    truth = [np.array([5.0, -3.0, 0.4])]
    for u in true_inc:
        truth.append(se2_compose(truth[-1], u))
    truth = np.array(truth)
    odo_inc = np.vstack([np.zeros((1, 3)), true_inc])
    odo_inc[1:, :2] += rng.normal(0, odo_sigma[0], (n - 1, 2))
    odo_inc[1:, 2] += yaw_bias + rng.normal(0, odo_sigma[1], n - 1)
    s = np.array([meas_sigma[0], meas_sigma[0], meas_sigma[1]])
    z = truth + rng.normal(0, 1, (n, 3)) * s
    cov = np.tile(np.diag(s ** 2), (n, 1, 1))
    return truth, z, cov, odo_inc


def _rms(est, truth):
    e = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    return float(np.sqrt(np.mean(e ** 2))), float(np.rad2deg(np.sqrt(np.mean(wrap_angle(est[:, 2] - truth[:, 2]) ** 2))))


def test_smoothing_beats_the_measurements_and_finds_the_gyro_bias():
    truth, z, cov, inc = _chain()
    r = ps.smooth(z, cov, inc, ps.odometry_covariances(inc), full=True)
    pos_z, yaw_z = _rms(z, truth)
    pos_s, yaw_s = _rms(r.poses, truth)
    assert pos_s < 0.5 * pos_z and yaw_s < 0.5 * yaw_z
    assert np.median(r.bias) == pytest.approx(np.deg2rad(0.03), rel=0.2)
    # the odometry is 4x better than its default noise model: the variance components see it
    assert r.noise_scales[0] == pytest.approx(1.0, rel=0.3) and r.noise_scales[1] < 0.3
    assert r.n_absolute == len(z) and r.iterations >= 2
    sd = np.sqrt(np.diagonal(r.covariances, axis1=1, axis2=2))
    assert (sd[:, :2] < 0.05).all() and np.isfinite(sd).all()
    # the odometry alone (from the true start) drifts far more than either
    dead = [truth[0]]
    for u in inc[1:]:
        dead.append(se2_compose(dead[-1], u))
    assert _rms(np.array(dead), truth)[0] > 5 * pos_s


def test_an_odometry_noisier_than_its_model_is_found_out():
    # yaw increments 20x noisier than the default model: trusting the model spoils the yaw
    truth, z, cov, inc = _chain(seed=2, odo_sigma=(0.01, np.deg2rad(0.2)), meas_sigma=(0.01, np.deg2rad(0.01)))
    q = ps.odometry_covariances(inc)
    fixed = ps.smooth(z, cov, inc, q, adapt=0)
    r = ps.smooth(z, cov, inc, q, full=True)
    assert _rms(r.poses, truth)[1] < 0.5 * _rms(fixed, truth)[1]
    assert _rms(r.poses, truth)[1] < _rms(z, truth)[1]
    assert r.noise_scales[2] > 50


def test_a_stretch_without_measurements_is_bridged_by_the_odometry():
    truth, z, cov, inc = _chain(seed=1)
    ok = np.ones(len(z), bool)
    ok[120:170] = False
    z[120:170] += 5.0  # wrong, and unused
    est = ps.smooth(z, cov, inc, ps.odometry_covariances(inc), ok=ok)
    assert _rms(est[120:170], truth[120:170])[0] < 0.05
    cov_nan = cov.copy()
    cov_nan[120:170] = np.nan  # the same through non-finite covariances (failed registrations)
    assert np.allclose(ps.smooth(z, cov_nan, inc, ps.odometry_covariances(inc)), est)


def test_matches_a_linear_least_squares_on_a_straight_line():
    # yaw 0, straight: the problem is linear, one Gauss-Newton step is the exact solution
    n = 5
    z = np.column_stack([np.arange(n) * 1.0 + np.array([0.1, -0.1, 0.05, 0.0, -0.05]), np.zeros(n), np.zeros(n)])
    inc = np.zeros((n, 3))
    inc[1:, 0] = 1.0
    cov = np.tile(np.diag([0.1 ** 2, 0.1 ** 2, 1e-6]), (n, 1, 1))
    qcov = np.tile(np.diag([0.1 ** 2, 0.1 ** 2, 1e-6]), (n, 1, 1))
    est = ps.smooth(z, cov, inc, qcov, adapt=0)  # the given weights, not re-estimated
    # x: minimise sum (x_i - z_i)^2 + sum (x_i - x_{i-1} - 1)^2
    A = np.vstack([np.eye(n), (np.eye(n, k=0) - np.eye(n, k=-1))[1:]])
    b = np.concatenate([z[:, 0], np.ones(n - 1)])
    x_ls = np.linalg.lstsq(A, b, rcond=None)[0]
    assert np.allclose(est[:, 0], x_ls, atol=1e-6)


def test_bad_input_is_rejected():
    _, z, cov, inc = _chain(n=20)
    q = ps.odometry_covariances(inc)
    with pytest.raises(ValueError):
        ps.smooth(z, cov, inc[:-1], q)
    with pytest.raises(ValueError):
        ps.smooth(z, cov, inc, q, ok=np.zeros(len(z), bool))


def test_odometry_covariances_grow_with_the_motion():
    inc = mcl.odometry_increments(np.array([[0, 0, 0], [0.1, 0, 0], [2.1, 0, 0.5]], float))
    c = ps.odometry_covariances(inc)
    assert c[2, 0, 0] > c[1, 0, 0] > 0 and c[2, 2, 2] > c[1, 2, 2] > 0
