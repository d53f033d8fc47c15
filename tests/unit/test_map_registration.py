import numpy as np
import pytest
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import map_registration as mr
from backend.algorithms.geometry import wrap_angle


@pytest.fixture(scope="module")
def segs():
    return S.rectangles_map()[0]


def _scan_3d(pose, segs, rng, heights=(0.5, 10.0), n=1500, noise=0.01):
    """Wall points with heights seen from pose (robot frame), as a levelled 3D wall sample."""
    xy = S.ray_cast(pose, segs, n_beams=720)
    xy = xy[rng.integers(0, len(xy), n)] + rng.normal(0, noise, (n, 2))
    z = rng.uniform(*heights, n)
    return np.column_stack([xy, z])


def _mistilted(p, tilt_x, tilt_y):
    """What a levelling error does (the opposite of the registration's correction, first order)."""
    q = p.copy()
    q[:, 0] -= tilt_y * p[:, 2]
    q[:, 1] += tilt_x * p[:, 2]
    return q


def _err(x, truth):
    return float(np.hypot(*(x[:2] - truth[:2]))), float(np.rad2deg(abs(wrap_angle(x[2] - truth[2]))))


def test_registers_from_an_offset_start(segs):
    rng = np.random.default_rng(0)
    truth = S.loop_path()[7]
    p = _scan_3d(truth, segs, rng)[:, :2]
    start = truth + np.array([0.12, -0.08, np.deg2rad(1.0)])
    x, cov, ok, n_in, rms, it, tilt = mr.register_scan(p, start, segs)
    e, ey = _err(x, truth)
    assert ok and e < 0.004 and ey < 0.02
    assert n_in > 1000 and rms < 0.02 and it >= 4
    assert np.allclose(tilt, 0.0)
    assert np.isfinite(cov).all() and (np.linalg.eigvalsh(cov) > 0).all()
    # the start's error is far outside what the covariance allows; the result's is not
    assert np.hypot(0.12, 0.08) > 10 * np.sqrt(np.trace(cov[:2, :2]))


def test_levelling_error_is_estimated_from_the_heights(segs):
    rng = np.random.default_rng(1)
    truth = S.loop_path()[30] + np.array([0.0, 0.0, 0.5])  # facing obliquely: both tilts move points
    tilt_x, tilt_y = np.deg2rad(0.3), np.deg2rad(-0.25)
    p = _mistilted(_scan_3d(truth, segs, rng), tilt_x, tilt_y)
    flat, *_ = mr.register_scan(p[:, :2], truth, segs)  # without the heights: pulled off by the tilt
    x, _, ok, *_rest, tilt = mr.register_scan(p, truth, segs)
    assert _err(flat, truth)[0] > 0.015
    assert ok and _err(x, truth)[0] < 0.004
    assert np.allclose(tilt, [tilt_x, tilt_y], atol=np.deg2rad(0.012))
    off, *_ = mr.register_scan(p, truth, segs, mr.RegistrationConfig(estimate_tilt=False))
    assert _err(off, truth)[0] > 0.015  # the option really switches it off


def test_map_error_enters_the_covariance(segs):
    rng = np.random.default_rng(2)
    truth = S.loop_path()[12]
    p = _scan_3d(truth, segs, rng, n=800)[:, :2]
    _, c0, *_ = mr.register_scan(p, truth, segs, mr.RegistrationConfig(map_corner_sigma=0.0))
    _, c2, *_ = mr.register_scan(p, truth, segs, mr.RegistrationConfig(map_corner_sigma=0.02))
    assert np.linalg.eigvalsh(c2 - c0).min() > -1e-12  # more uncertain, in every direction
    assert np.sqrt(np.trace(c2[:2, :2])) > 3 * np.sqrt(np.trace(c0[:2, :2]))
    # ...and it is about right: registrations against maps with displaced corners scatter as predicted
    corners = mr.corner_ids(segs)
    errs = []
    for k in range(30):
        d = rng.normal(0, 0.02, (corners.max() + 1, 2))
        noisy = segs + np.column_stack([d[corners[:, 0]], d[corners[:, 1]]])
        x, *_ = mr.register_scan(p, truth, noisy)
        errs.append(x - truth)
    errs = np.array(errs)
    ratio = np.mean(errs[:, 0] ** 2 + errs[:, 1] ** 2) / np.trace(c2[:2, :2])
    assert 0.3 < ratio < 3.0


def test_unobservable_or_empty_scans_are_not_registered():
    corridor = np.array([[-50.0, 3.0, 50.0, 3.0], [-50.0, -3.0, 50.0, -3.0]])
    rng = np.random.default_rng(3)
    xs = rng.uniform(-20, 20, 400)
    p = np.column_stack([xs, np.where(rng.random(400) < 0.5, 3.0, -3.0)])
    start = np.array([0.3, 0.1, 0.0])
    x, cov, ok, *_ = mr.register_scan(p, start, corridor)
    assert not ok and np.array_equal(x, start) and np.isnan(cov).all()
    x, cov, ok, n_in, *_ = mr.register_scan(np.zeros((5, 2)), start, corridor)
    assert not ok and n_in == 0


def test_register_scans_keeps_the_start_where_it_fails(segs):
    rng = np.random.default_rng(4)
    path = S.loop_path()[:4]
    scans = [_scan_3d(p, segs, rng) for p in path]
    scans[2] = scans[2][:3]  # too few points
    starts = path + np.array([0.05, 0.05, 0.002])
    reg = mr.register_scans(scans, starts, segs)
    assert reg.ok.tolist() == [True, True, False, True]
    assert np.array_equal(reg.poses[2], starts[2])
    assert np.hypot(*(reg.poses[reg.ok, :2] - path[reg.ok, :2]).T).max() < 0.004
    with pytest.raises(ValueError):
        mr.register_scans(scans, starts[:3], segs)
