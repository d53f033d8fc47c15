"""The heading check (algorithms/heading_check.py): the scanner's constant yaw offset of a
recording from the reference's own track."""

import numpy as np
import pytest

from backend.algorithms import heading_check as hc


def _drive(n=60, speed=1.0, period=1.2, turns=((20, 25, np.pi / 2), (45, 50, -np.pi / 2))):
    """(n, 3) true x, y, yaw of a robot driving straight at `speed`, turning by the given angles
    between the given scans, moving where it points (no side slip)."""
    yaw = np.zeros(n)
    for a, b, ang in turns:
        yaw[a:b] += np.linspace(0, ang, b - a, endpoint=False)
        yaw[b:] += ang
    xy = np.zeros((n, 2))
    for i in range(1, n):
        h = 0.5 * (yaw[i - 1] + yaw[i])
        xy[i] = xy[i - 1] + speed * period * np.array([np.cos(h), np.sin(h)])
    return np.column_stack([xy, yaw])


def _odometry(truth, rot=0.4, shift=(3.0, -2.0)):
    """The robot's own frame: the truth turned and shifted (a drift-free odometry)."""
    c, s = np.cos(rot), np.sin(rot)
    xy = truth[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(shift)
    return np.column_stack([xy, truth[:, 2] + rot])


def _covs(n, pos_sigma, yaw_sigma):
    return np.tile(np.diag([pos_sigma ** 2, pos_sigma ** 2, yaw_sigma ** 2]), (n, 1, 1))


def test_finds_the_offset_on_straight_stretches_and_its_sigma_is_calibrated():
    rng = np.random.default_rng(2)
    truth = _drive()
    odo = _odometry(truth)
    delta, pos_s, yaw_s = np.deg2rad(0.3), 0.01, np.deg2rad(0.01)
    z, checks = [], []
    for _ in range(300):
        est = truth + np.column_stack([rng.normal(0, pos_s, (len(truth), 2)), rng.normal(0, yaw_s, len(truth))])
        est[:, 2] += delta
        c = hc.heading_check(est, _covs(len(est), pos_s, yaw_s), odo, np.ones(len(est), bool), prior_sigma=1.0)
        z.append((c.measured - delta) / c.measured_sigma)
        checks.append(c)
    z = np.abs(np.array(z))
    assert checks[0].n_windows >= 4  # the turns' windows are not used
    assert all(np.all(np.diff(c.windows.ravel()) > 0) for c in checks)  # they do not overlap
    assert 0.6 <= np.mean(z <= 1) <= 0.8 and 0.9 <= np.mean(z <= 2) <= 0.99
    assert np.rad2deg(np.mean([c.measured_sigma for c in checks])) < 0.1


def test_a_turning_robot_is_no_straight_stretch_and_invalid_scans_are_left_out():
    truth = _drive(turns=[(i, i + 1, np.deg2rad(2.0)) for i in range(0, 60, 2)])
    odo = _odometry(truth)
    c = hc.heading_check(truth, _covs(60, 0.01, 0.001), odo, np.ones(60, bool), prior_sigma=0.01)
    assert c.n_windows == 0 and c.offset == 0.0 and c.sigma == 0.01  # nothing measured: the prior stays
    straight = _drive(turns=())
    c = hc.heading_check(straight, _covs(60, 0.01, 0.001), _odometry(straight), np.arange(60) % 7 != 3,
                         prior_sigma=0.01)
    assert c.n_windows == 0


def test_prior_weighs_the_check_and_no_prior_takes_nothing_out():
    truth = _drive(turns=())
    est = truth.copy()
    est[:, 2] += 0.004
    covs, odo, ok = _covs(60, 0.02, 0.001), _odometry(truth), np.ones(60, bool)
    c = hc.heading_check(est, covs, odo, ok, prior_sigma=0.003)
    assert c.measured == pytest.approx(0.004, abs=1e-9)  # noise-free: exact
    k = 0.003 ** 2 / (0.003 ** 2 + c.measured_sigma ** 2)
    assert c.offset == pytest.approx(k * 0.004) and c.sigma == pytest.approx(np.sqrt(k) * c.measured_sigma)
    assert c.sigma < min(0.003, c.measured_sigma)
    none = hc.heading_check(est, covs, odo, ok, prior_sigma=0.0)
    assert none.offset == 0.0 and none.sigma == 0.0 and none.measured == pytest.approx(0.004)


def test_windows_scattering_beyond_their_sigmas_widen_the_check():
    truth = _drive(turns=())
    est = truth.copy()
    covs, odo, ok = _covs(60, 0.001, 1e-5), _odometry(truth), np.ones(60, bool)
    est[::14, 1] += 0.05  # every other window's chord turned by far more than 1 mm allows
    c = hc.heading_check(est, covs, odo, ok, prior_sigma=1.0)
    assert c.scale > 10
    off, sig = hc.window_offsets(est, covs, odo, c.windows)
    assert c.measured_sigma == pytest.approx(np.sqrt(c.scale / np.sum(sig ** -2.0)))
    assert c.measured_sigma > np.std(off) / np.sqrt(len(off)) * 0.9


def test_take_out_turns_about_the_scanner_centre():
    est = np.array([[1.0, 2.0, 0.5], [0.0, 0.0, -3.1]])
    out = hc.take_out(est, 0.1)
    assert np.allclose(out[:, :2], est[:, :2]) and out[0, 2] == pytest.approx(0.4)
    assert out[1, 2] == pytest.approx(-3.2 + 2 * np.pi)  # wrapped
    lever = hc.take_out(est, 0.01, mount_xy=(0.5, 0.0))
    # a scanner 0.5 m ahead turned by d moves the pose by d (R(yaw) (0, -0.5)); taken out: back
    assert lever[0, :2] == pytest.approx(est[0, :2] - 0.01 * np.array([np.sin(0.5) * 0.5, -np.cos(0.5) * 0.5]))


class _Stream:
    def __init__(self, t, poses6):
        self.t, self.p = t, poses6

    def at_times(self, ts):
        return np.array([self.p[np.searchsorted(self.t, x)] for x in np.atleast_1d(ts)])


def _pipeline_case(delta, prior):
    """An MCL output (run_mcl_on_dataset's dict, the parts check_mcl reads) of a straight drive
    whose yaw is off by delta, with a scanner term of sigma prior."""
    from types import SimpleNamespace

    truth = _drive(turns=())
    n = len(truth)
    ts = np.arange(n) * 1.2
    odo6 = np.zeros((n, 6))
    odo6[:, [0, 1, 5]] = _odometry(truth)
    ds = SimpleNamespace(odometry_gyro=_Stream(ts, odo6), odometry=None, scan_timestamps=ts)
    est = truth + [0.0, 0.0, delta]
    S = np.zeros((n, 3, 3))
    S[:, 2, 2] = prior ** 2
    C = _covs(n, 0.01, 0.001) + S
    res = SimpleNamespace(estimates=est.copy(), particles=np.repeat(est, 2, axis=0).astype(np.float32),
                          particle_offsets=np.arange(0, 2 * n + 1, 2))
    out = {"result": res, "error": {"covariances": C, "sensor_covariances": S, "config": {"mount_xy": (0.0, 0.0)}}}
    return ds, out, truth


def test_check_mcl_takes_the_offset_out_of_estimates_particles_and_term():
    from backend.pipelines import reference_scanner as rs

    delta, prior = np.deg2rad(0.3), np.deg2rad(0.2)
    ds, out, truth = _pipeline_case(delta, prior)
    valid = np.ones(len(truth), bool)
    rs.check_mcl(ds, out, valid)
    hc_ = out["error"]["heading_check"]
    res = out["result"]
    # noise-free track: the check measures delta; the prior shrinks what is taken out a little
    assert np.deg2rad(hc_["measured_deg"]) == pytest.approx(delta, abs=1e-9)
    assert 0.5 * delta < np.deg2rad(hc_["offset_deg"]) < delta
    assert np.allclose(res.estimates[:, 2], truth[:, 2] + delta - np.deg2rad(hc_["offset_deg"]))
    assert np.allclose(res.particles[::2], res.estimates, atol=1e-5)  # the particles moved with them
    S = out["error"]["sensor_covariances"]
    assert np.allclose(np.sqrt(S[:, 2, 2]), np.deg2rad(hc_["sigma_deg"])) and hc_["sigma_deg"] < np.rad2deg(prior)
    # the covariance keeps its other terms
    assert np.allclose(out["error"]["covariances"] - S, _covs(len(truth), 0.01, 0.001))
    # a sharper check given afterwards (the refined track's) replaces this one: undone, then its own
    sharp = hc.HeadingCheck(delta, 1e-4, delta, 1e-4, prior, 5, 1.0, np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    rs.check_mcl(ds, out, valid, sharp)
    assert np.allclose(res.estimates[:, 2], truth[:, 2])


def test_check_mcl_changes_nothing_without_a_prior():
    from backend.pipelines import reference_scanner as rs

    ds, out, truth = _pipeline_case(np.deg2rad(0.3), 0.0)
    before = {k: v.copy() for k, v in out["error"].items() if isinstance(v, np.ndarray)}
    est = out["result"].estimates.copy()
    rs.check_mcl(ds, out, np.ones(len(truth), bool))
    assert "heading_check" not in out["error"]
    assert np.array_equal(out["result"].estimates, est)
    assert all(np.array_equal(out["error"][k], v) for k, v in before.items())
