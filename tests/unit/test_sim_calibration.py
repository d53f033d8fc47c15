"""The ScanDriveDuo's true calibration: draws inside their bounds, and the rays it bends."""


import numpy as np
import pytest

from backend.algorithms import geometry
from backend.hardware.scandrive import ScanDriveConfig, line_rays
from backend.hardware.scanner_calibration import (
    CalibrationConfig,
    ScannerCalibration,
    drive_rate,
    scanner_of_line,
)
from backend.hardware.timing import ScanTiming, TimingConfig

CFG = ScanDriveConfig()
ELEV = CFG.beam_elevations()


def _poses(n=CFG.n_lines, seed=0):
    """A robot on a slope, turning: rotations everywhere, so frames can't cancel by accident."""
    rng = np.random.default_rng(seed)
    p = np.zeros((n, 6))
    p[:, :3] = [3.0, -1.0, 0.2] + 0.01 * np.arange(n)[:, None]
    p[:, 3:] = [0.05, -0.08, 0.7] + rng.normal(0, 0.01, (n, 3))
    return p


def _calib(offset=None, tilt=None, encoder=0.0):
    return ScannerCalibration(np.zeros((2, 3)) if offset is None else offset,
                              np.zeros((2, 3)) if tilt is None else tilt, encoder)


def _endpoints(rays, r):
    return rays[..., :3] + r * rays[..., 3:]


def _azimuth(rays):
    return np.arctan2(rays[..., 4], rays[..., 3])


def test_identity_is_line_rays_bit_for_bit():
    poses = _poses()
    ident = ScannerCalibration()
    assert ident.is_identity
    np.testing.assert_array_equal(ident.sensor_rays(CFG, poses), line_rays(CFG, poses))
    zero_dt = np.zeros((CFG.n_lines, CFG.n_beams))
    np.testing.assert_array_equal(ident.sensor_rays(CFG, poses, zero_dt), line_rays(CFG, poses))
    # ... and the general path (forced by a beam_dt too small to matter) agrees to rounding.
    tiny = np.full((CFG.n_lines, CFG.n_beams), 1e-300)
    np.testing.assert_allclose(ident.sensor_rays(CFG, poses, tiny), line_rays(CFG, poses), rtol=0, atol=1e-12)
    rot = CFG.__class__(mount_rpy=(0.01, -0.02, 0.3))
    np.testing.assert_allclose(ident.sensor_rays(rot, poses, tiny), line_rays(rot, poses), rtol=0, atol=1e-12)


def test_draw_within_bounds_and_fixed_per_seed():
    cfg = CalibrationConfig()
    a = ScannerCalibration.draw(cfg, np.random.default_rng(7))
    b = ScannerCalibration.draw(cfg, np.random.default_rng(7))
    c = ScannerCalibration.draw(cfg, np.random.default_rng(8))
    np.testing.assert_array_equal(a.offset_m, b.offset_m)
    np.testing.assert_array_equal(a.tilt_rad, b.tilt_rad)
    assert a.encoder_offset_rad == b.encoder_offset_rad
    assert not np.array_equal(a.offset_m, c.offset_m) and not a.is_identity
    with pytest.raises(ValueError):
        a.offset_m[0, 0] = 1.0  # a recording's calibration can't be edited in place

    draws = [ScannerCalibration.draw(cfg, np.random.default_rng(s)) for s in range(2000)]
    off = np.array([d.offset_m for d in draws]) * 1e3  # mm
    tilt = np.degrees([d.tilt_rad for d in draws])
    enc = np.degrees([d.encoder_offset_rad for d in draws])
    for values, bound in ((off, np.array(cfg.offset_bound_mm)), (tilt, np.array(cfg.tilt_bound_deg)),
                          (enc, cfg.encoder_offset_bound_deg)):
        assert np.all(np.abs(values) <= bound)
        # Uniform in +-bound: it fills the band (sigma = bound / sqrt 3), centred on zero.
        sigma = values.std(axis=0)
        np.testing.assert_allclose(sigma, np.broadcast_to(bound / np.sqrt(3), np.shape(sigma)), rtol=0.1)
        assert np.all(np.abs(values.mean(axis=0)) < 0.1 * np.asarray(bound))
    # The two scanners are drawn independently.
    assert abs(np.corrcoef(off[:, 0, 0], off[:, 1, 0])[0, 1]) < 0.1


def test_zero_bounds_draw_the_identity():
    cfg = CalibrationConfig(offset_bound_mm=(0, 0, 0), tilt_bound_deg=(0, 0, 0), encoder_offset_bound_deg=0)
    cal = ScannerCalibration.draw(cfg, np.random.default_rng(3))
    assert cal.is_identity
    np.testing.assert_array_equal(cal.sensor_rays(CFG, _poses()), line_rays(CFG, _poses()))


def test_bad_config_is_refused():
    with pytest.raises(ValueError):
        CalibrationConfig(offset_bound_mm=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError):
        CalibrationConfig(encoder_offset_bound_deg=float("nan"))
    with pytest.raises(ValueError):
        ScannerCalibration(np.zeros(3), np.zeros((2, 3)))


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_tilt_moves_a_beam_at_r_by_r_delta(axis):
    """A tilt delta about a line-frame axis moves a beam at range r by r * delta * sin(beam, axis)."""
    delta, r = np.radians(0.3), 20.0
    poses = _poses()
    tilt = np.zeros((2, 3))
    tilt[0, axis] = delta
    bent = _calib(tilt=tilt).sensor_rays(CFG, poses)
    ideal = line_rays(CFG, poses)
    moved = np.linalg.norm(_endpoints(bent, r) - _endpoints(ideal, r), axis=-1)
    # Beam in the scanner frame: (cos el, 0, sin el); its angle to the tilt axis.
    beam = np.stack([np.cos(ELEV), np.zeros_like(ELEV), np.sin(ELEV)], -1)
    sin_angle = np.linalg.norm(np.cross(beam, np.eye(3)[axis]), axis=-1)
    expected = 2 * r * np.sin(delta / 2) * sin_angle  # chord of the turn
    np.testing.assert_allclose(moved[:90], np.broadcast_to(expected, (90, CFG.n_beams)), rtol=0, atol=1e-9)
    assert np.max(moved[:90]) == pytest.approx(r * delta, rel=1e-4)  # ~ r * delta = 10.5 cm at 20 m
    np.testing.assert_allclose(moved[90:], 0.0, atol=1e-9)  # scanner 1 untouched


def test_rays_match_a_beam_by_beam_reference():
    """World ray = robot pose @ mount @ Rz(drive angle) @ scanner's (tilt, offset) @ beam, composed slowly."""
    cal = ScannerCalibration.draw(CalibrationConfig(), np.random.default_rng(12))
    cfg = ScanDriveConfig(mount_rpy=(0.01, -0.02, 0.3))
    dt = np.random.default_rng(2).uniform(0, 0.007, (cfg.n_lines, cfg.n_beams))
    poses = _poses()
    rays = cal.sensor_rays(cfg, poses, dt)
    S = cal.scanner_matrices()
    for line in (0, 37, 89, 90, 151, 179):
        k = line // 90
        for b in (0, 45, 90, 133, 180):
            turn = np.eye(4)
            theta = cfg.drive_angles()[line] + cal.encoder_offset_rad + np.pi / cfg.scan_period * dt[line, b]
            turn[:3, :3] = geometry.rot_z(theta)
            T = geometry.pose_to_matrix(poses[line]) @ cfg.mount_matrix() @ turn @ S[k]
            R = geometry.rot_from_euler(*cal.tilt_rad[k])
            np.testing.assert_allclose(S[k][:3, :3], R)
            el = ELEV[b]
            np.testing.assert_allclose(rays[line, b, :3], T[:3, 3], atol=1e-12)
            np.testing.assert_allclose(rays[line, b, 3:], T[:3, :3] @ [np.cos(el), 0.0, np.sin(el)], atol=1e-12)


def test_tilt_signs_follow_the_project_convention():
    """+delta about the plane's normal (y) turns x towards -z (geometry.rot_y): elevations drop by delta;
    +delta about z turns that scanner's plane like the drive does: its azimuths grow by delta."""
    delta = np.radians(0.3)
    still = np.zeros((CFG.n_lines, 6))
    side = np.abs(np.degrees(ELEV)) < 80
    pitch = _calib(tilt=np.array([[0, delta, 0], [0, delta, 0]])).sensor_rays(CFG, still)
    el = np.arcsin(np.clip(pitch[..., 5], -1, 1))
    np.testing.assert_allclose((el - ELEV)[:, side], -delta, atol=1e-9)
    yaw = _calib(tilt=np.array([[0, 0, delta], [0, 0, 0]])).sensor_rays(CFG, still)
    d_az = np.angle(np.exp(1j * (_azimuth(yaw) - _azimuth(line_rays(CFG, still)))))
    np.testing.assert_allclose(d_az[:90, side], delta, atol=1e-9)
    np.testing.assert_allclose(d_az[90:, side], 0.0, atol=1e-9)


def test_offset_translates_every_beam_of_that_scanner():
    off = np.zeros((2, 3))
    off[1] = [0.008, -0.005, 0.01]
    poses = _poses()
    bent = _calib(offset=off).sensor_rays(CFG, poses)
    ideal = line_rays(CFG, poses)
    np.testing.assert_allclose(bent[..., 3:], ideal[..., 3:], atol=1e-12)  # directions unchanged
    shift = np.linalg.norm(bent[..., :3] - ideal[..., :3], axis=-1)
    np.testing.assert_allclose(shift[90:], np.linalg.norm(off[1]), rtol=1e-9)
    np.testing.assert_allclose(shift[:90], 0.0, atol=1e-12)
    # The radial offset points out along the line's own half plane (in the drive frame).
    still = np.zeros((CFG.n_lines, 6))
    radial = _calib(offset=np.array([[0.01, 0, 0], [0.01, 0, 0]])).sensor_rays(CFG, still)
    o = radial[:, 0, :3] - np.array(CFG.mount_xyz)
    np.testing.assert_allclose(np.arctan2(o[:, 1], o[:, 0]), np.angle(np.exp(1j * CFG.drive_angles())), atol=1e-9)


def test_encoder_offset_turns_every_line_by_the_offset():
    eps = np.radians(0.25)
    still = np.zeros((CFG.n_lines, 6))  # sensor frame = world frame turned by nothing
    bent = _calib(encoder=eps).sensor_rays(CFG, still)
    ideal = line_rays(CFG, still)
    side = np.abs(np.degrees(ELEV)) < 89.5  # straight up / down have no azimuth
    d_az = np.angle(np.exp(1j * (_azimuth(bent) - _azimuth(ideal))))[:, side]
    np.testing.assert_allclose(d_az, eps, atol=1e-9)
    np.testing.assert_allclose(bent[..., 5], ideal[..., 5], atol=1e-12)  # elevations unchanged
    # The same as a robot turned by eps (the mount is on the axis): every line, both scanners.
    turned = line_rays(CFG, still + [0, 0, 0, 0, 0, eps])
    np.testing.assert_allclose(bent, turned, atol=1e-12)


def test_beam_dt_turns_each_beam_by_drive_rate_dt():
    timing = ScanTiming(TimingConfig(), np.random.default_rng(0))
    dt = timing.beam_time_offsets(CFG)
    assert drive_rate(CFG) == np.pi / CFG.scan_period
    still = np.zeros((CFG.n_lines, 6))
    bent = ScannerCalibration().sensor_rays(CFG, still, dt)
    ideal = line_rays(CFG, still)
    side = np.abs(np.degrees(ELEV)) < 89.5
    d_az = np.angle(np.exp(1j * (_azimuth(bent) - _azimuth(ideal))))
    np.testing.assert_allclose(d_az[:, side], (drive_rate(CFG) * dt)[:, side], atol=1e-9)
    # The last beam of a line lags by half a mirror turn: about 1 deg of drive, a line step's half.
    assert np.degrees(d_az[0, -2]) == pytest.approx(0.99, abs=0.02)
    # An arbitrary per-beam delay is honoured beam by beam too.
    rnd = np.random.default_rng(1).uniform(0, 0.01, dt.shape)
    d_rnd = np.angle(np.exp(1j * (_azimuth(ScannerCalibration().sensor_rays(CFG, still, rnd)) - _azimuth(ideal))))
    np.testing.assert_allclose(d_rnd[:, side], (drive_rate(CFG) * rnd)[:, side], atol=1e-9)
    with pytest.raises(ValueError):
        ScannerCalibration().sensor_rays(CFG, still, dt[:, :10])


def test_offset_origin_follows_the_drive_during_the_line():
    """With beam_dt the optical centre, off the axis, turns on with the drive beam by beam."""
    off = np.array([[0.01, 0.0, 0.0], [0.01, 0.0, 0.0]])
    dt = np.tile(np.linspace(0, 0.0067, CFG.n_beams), (CFG.n_lines, 1))
    rays = _calib(offset=off).sensor_rays(CFG, np.zeros((CFG.n_lines, 6)), dt)
    o = rays[..., :3] - np.array(CFG.mount_xyz)
    az = np.arctan2(o[..., 1], o[..., 0])
    expected = CFG.drive_angles()[:, None] + drive_rate(CFG) * dt
    np.testing.assert_allclose(np.angle(np.exp(1j * (az - expected))), 0.0, atol=1e-9)


def test_rays_are_unit_and_scanners_split_at_90():
    cal = ScannerCalibration.draw(CalibrationConfig(), np.random.default_rng(5))
    dt = ScanTiming(TimingConfig(), np.random.default_rng(0)).beam_time_offsets(CFG)
    rays = cal.sensor_rays(CFG, _poses(), dt)
    assert rays.shape == (CFG.n_lines, CFG.n_beams, 6)
    np.testing.assert_allclose(np.linalg.norm(rays[..., 3:], axis=-1), 1.0, atol=1e-12)
    k = scanner_of_line(CFG)
    assert np.all(k[:90] == 0) and np.all(k[90:] == 1)
    # Nominal: scanner 1 is scanner 0 turned half a turn; the draw changes that by its mountings.
    np.testing.assert_allclose(ScannerCalibration().relative_pose()[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-15)
    rel = cal.relative_pose()
    assert not np.allclose(rel, ScannerCalibration().relative_pose(), atol=1e-4)
    # Its translation is the distance between the two optical centres, seen from scanner 0.
    np.testing.assert_allclose(np.linalg.norm(rel[:3, 3]), np.linalg.norm(_in_frame0(cal)), rtol=1e-9)
    d = cal.to_dict()
    assert np.max(np.abs(d["offset_mm"])) <= 10 and abs(d["encoder_offset_deg"]) <= 0.3


def _in_frame0(cal):
    """Scanner 1's optical centre minus scanner 0's, in the drive frame at drive angle 0."""
    return np.diag([-1.0, -1.0, 1.0]) @ cal.offset_m[1] - cal.offset_m[0]
