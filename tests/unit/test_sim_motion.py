"""Motion realism (issue 23.4): wheel slip, accelerometer levelling, ride disturbance.

Statistics of each source against its MotionConfig parameters, and "off" (None) leaving the
odometry and the fusion bit for bit as before.
"""

import hashlib

import numpy as np
import pytest

from backend.hardware.motion import (
    GRAVITY,
    MotionConfig,
    RideDisturbance,
    accelerometer_noise_sigma,
    accelerometer_tilt,
    corner_intervals,
    turn_skid_factors,
)
from backend.hardware.odometry import (
    GyroConfig,
    OdometryConfig,
    fuse_odometry_gyro,
    simulate_gyro,
    simulate_wheel_odometry,
)
from backend.hardware.path import SmoothPath

EXACT_WHEELS = OdometryConfig(radius_error_left=0, radius_error_right=0, track_width_error=0, slip_noise=0, turn_slip=0)
EXACT_GYRO = GyroConfig(bias_deg_s=(0.0, 0.0, 0.0), bias_walk_deg_s_sqrt_s=0.0, noise_deg_s=0.0)
QUIET = dict(accel_noise_ug_sqrt_hz=0.0, accel_bias_mg=0.0)
NO_RIDE = dict(ramp_share=0.0, cobble_share=0.0, grass_edges_per_km=0.0)


def _slope_run(grade, duration=60.0, v=1.0):
    """Straight run at speed v (along the ground) up a constant grade (negative: down)."""
    t = np.arange(0.0, duration, 0.01)
    run = v * t / np.sqrt(1 + grade**2)
    p = np.zeros((len(t), 6))
    p[:, 0], p[:, 2], p[:, 4] = run, grade * run, -np.arctan(grade)  # nose up climbing
    return t, p


def _circle_run(duration=120.0, v=1.1, radius=20.0, hilly=False):
    t = np.arange(0.0, duration, 0.01)
    yaw = v / radius * t
    p = np.zeros((len(t), 6))
    p[:, 0] = radius * np.sin(yaw)
    p[:, 1] = radius * (1 - np.cos(yaw))
    p[:, 5] = np.angle(np.exp(1j * yaw))
    if hilly:
        p[:, 2] = 0.4 * np.sin(0.05 * t)
        p[:, 3] = 0.02 * np.sin(0.3 * t)
        p[:, 4] = -0.03 * np.cos(0.05 * t)
    return t, p, yaw


# ---------------------------------------------------------------------------------------------
# "off" changes nothing


def _odometry_digest(**motion_kw):
    t, p, _ = _circle_run(90.0, radius=15.0, hilly=True)
    odo, ds = simulate_wheel_odometry(t, p, np.random.default_rng(11), **motion_kw.get("odo", {}))
    imu = simulate_gyro(t, p, np.random.default_rng(12))
    og = fuse_odometry_gyro(odo.timestamps, ds, imu, t, p, np.random.default_rng(13), **motion_kw.get("fuse", {}))
    h = hashlib.sha256()
    for a in (odo.timestamps, odo.poses, ds, imu.angular_velocity, og.timestamps, og.poses):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# The digest of the same run through odometry.py as it was before the motion hooks (commit
# 2f973af), computed on the development machine. If numpy/scipy change their random streams
# or rounding, recompute it from that commit's odometry.py.
BEFORE_HOOKS = "986bbeb341b70454d7df910fb9ee1a4098e051858ae1d1f410c274eec6464a86"


@pytest.mark.x86_v3_digest
def test_none_leaves_odometry_and_fusion_bit_identical():
    assert _odometry_digest() == BEFORE_HOOKS
    assert _odometry_digest(odo={"motion": None}, fuse={"motion": None}) == BEFORE_HOOKS


@pytest.mark.x86_v3_digest
def test_switched_off_parts_do_not_touch_the_existing_streams():
    off = MotionConfig(grade_slip=0.0, turn_skid=0.0, level_from_specific_force=False)
    rng = np.random.default_rng(99)
    kw = {"odo": {"motion": off, "motion_rng": rng}, "fuse": {"motion": off, "motion_rng": rng}}
    assert _odometry_digest(**kw) == BEFORE_HOOKS
    # On, they change the outputs (so the digest can fail).
    on = {"odo": {"motion": MotionConfig(), "motion_rng": np.random.default_rng(1)},
          "fuse": {"motion": MotionConfig(), "motion_rng": np.random.default_rng(2)}}
    assert _odometry_digest(**on) != BEFORE_HOOKS


def test_motion_without_its_rng_is_refused():
    t, p = _slope_run(0.05, 5.0)
    with pytest.raises(ValueError, match="motion_rng"):
        simulate_wheel_odometry(t, p, np.random.default_rng(0), motion=MotionConfig())


def test_off_ride_leaves_the_poses():
    path = SmoothPath.through([(0, 0), (60, 0), (60, 60)], speed=1.15)
    rd = RideDisturbance(MotionConfig(**NO_RIDE), path, path.duration, np.random.default_rng(0))
    t = np.arange(0, path.duration, 0.01)
    p = np.random.default_rng(1).normal(size=(len(t), 6))
    np.testing.assert_array_equal(rd.apply(t, p), p)


# ---------------------------------------------------------------------------------------------
# 1. wheel slip


@pytest.mark.parametrize("grade", [-0.10, -0.05, 0.05, 0.10])
@pytest.mark.parametrize("k", [0.3, 0.5])
def test_wheel_distance_over_reads_climbing_and_under_reads_descending(grade, k):
    t, p = _slope_run(grade)
    _, true_ds = simulate_wheel_odometry(t, p, np.random.default_rng(0), EXACT_WHEELS)
    motion = MotionConfig(grade_slip=k, turn_skid=0.0)
    _, ds = simulate_wheel_odometry(t, p, np.random.default_rng(0), EXACT_WHEELS, motion, np.random.default_rng(1))
    np.testing.assert_allclose(true_ds.sum(), 59.9, rtol=1e-9)  # exact wheels: the true ground distance
    np.testing.assert_allclose(ds / true_ds - 1.0, k * grade, rtol=1e-6)


def test_slip_bias_survives_the_wheel_noise():
    """With the default (noisy) wheels, the mean per-metre bias up a 10 % grade is the configured 3 %."""
    t, p = _slope_run(0.10, duration=300.0)
    _, true_ds = simulate_wheel_odometry(t, p, np.random.default_rng(0), EXACT_WHEELS)
    true_len = true_ds.sum()
    rel = []
    for seed in range(5):
        _, ds = simulate_wheel_odometry(t, p, np.random.default_rng(seed), OdometryConfig(),
                                        MotionConfig(), np.random.default_rng(100 + seed))
        _, ds0 = simulate_wheel_odometry(t, p, np.random.default_rng(seed), OdometryConfig())
        rel.append((ds.sum() - ds0.sum()) / true_len)
    np.testing.assert_allclose(np.mean(rel), 0.3 * 0.10, rtol=0.02)


def test_turn_skid_factors_have_the_configured_sigma_and_correlation():
    cfg = MotionConfig(turn_skid=0.04, turn_skid_time=5.0)
    x = turn_skid_factors(400_000, 0.1, np.random.default_rng(3), cfg)
    assert abs(x.std() / 0.04 - 1) < 0.05
    lag = 50  # one correlation time at 10 Hz
    r = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert abs(r - np.exp(-1)) < 0.05
    # A shorter run draws a prefix of the same factors.
    np.testing.assert_array_equal(turn_skid_factors(1000, 0.1, np.random.default_rng(3), cfg), x[:1000])


def test_turn_skid_scales_the_measured_turns():
    """Per odometry step, measured / true yaw change - 1 is the skid factor (exact wheels otherwise)."""
    t, p, yaw = _circle_run(600.0, radius=10.0)
    motion = MotionConfig(grade_slip=0.0, turn_skid=0.05)
    odo, _ = simulate_wheel_odometry(t, p, np.random.default_rng(0), EXACT_WHEELS, motion, np.random.default_rng(7))
    true_dyaw = np.diff(np.interp(odo.timestamps, t, yaw))
    rel = np.diff(np.unwrap(odo.poses[:, 5])) / true_dyaw - 1
    expected = turn_skid_factors(len(true_dyaw), 0.1, np.random.default_rng(7).spawn(1)[0], motion)
    np.testing.assert_allclose(rel, expected, atol=1e-6)
    assert 0.8 < rel.std() / 0.05 < 1.2
    # On a straight line, no skid at all.
    t, p = _slope_run(0.0)
    odo, _ = simulate_wheel_odometry(t, p, np.random.default_rng(0), EXACT_WHEELS, motion, np.random.default_rng(7))
    assert np.all(odo.poses[:, 5] == 0)


# ---------------------------------------------------------------------------------------------
# 2. accelerometer tilt


def test_constant_forward_acceleration_reads_as_pitch_a_over_g():
    a = 0.5
    t = np.arange(0.0, 10.0, 0.01)
    p = np.zeros((len(t), 6))
    p[:, 0] = 0.5 * a * t**2
    tilt = accelerometer_tilt(t, p, np.random.default_rng(0), MotionConfig(**QUIET))
    mid = (t > 1) & (t < 9)
    np.testing.assert_allclose(tilt[mid, 1], -np.arctan(a / GRAVITY), rtol=1e-6)  # reads nose up
    np.testing.assert_allclose(tilt[mid, 0], 0.0, atol=1e-12)


def test_steady_turn_reads_as_roll_v_omega_over_g():
    v, r = 1.15, 5.0
    t, p, _ = _circle_run(60.0, v=v, radius=r)
    tilt = accelerometer_tilt(t, p, np.random.default_rng(0), MotionConfig(**QUIET))
    mid = (t > 2) & (t < 58)
    np.testing.assert_allclose(tilt[mid, 0], np.arctan(v * (v / r) / GRAVITY), rtol=1e-3)  # left turn: + roll
    np.testing.assert_allclose(tilt[mid, 1], 0.0, atol=1e-6)


def test_tilted_and_still_reads_the_true_tilt():
    t = np.arange(0.0, 5.0, 0.01)
    p = np.zeros((len(t), 6))
    p[:, 3], p[:, 4], p[:, 5] = 0.05, -0.08, 1.0
    tilt = accelerometer_tilt(t, p, np.random.default_rng(0), MotionConfig(**QUIET))
    np.testing.assert_allclose(tilt, np.tile([0.05, -0.08], (len(t), 1)), atol=1e-12)


@pytest.mark.parametrize("bandwidth", [0.0, 10.0])
def test_accelerometer_noise_and_bias_have_the_configured_sigma(bandwidth):
    t = np.arange(0.0, 200.0, 0.01)
    p = np.zeros((len(t), 6))
    cfg = MotionConfig(accel_noise_ug_sqrt_hz=400.0, accel_bias_mg=0.0, accel_bandwidth_hz=bandwidth)
    tilt = accelerometer_tilt(t, p, np.random.default_rng(4), cfg)
    sigma = accelerometer_noise_sigma(cfg, 0.01) / GRAVITY  # rad, small angles
    assert abs(tilt.std(axis=0).mean() / sigma - 1) < 0.05
    # The per-recording bias: its spread over recordings.
    cfg = MotionConfig(accel_noise_ug_sqrt_hz=0.0, accel_bias_mg=5.0)
    means = np.array([accelerometer_tilt(t[:10], p[:10], np.random.default_rng(s), cfg).mean(0) for s in range(400)])
    assert abs(means.std() / (5e-3) - 1) < 0.1


def _fuse_exact(t, p, motion):
    odo, ds = simulate_wheel_odometry(t, p, np.random.default_rng(0), EXACT_WHEELS)
    imu = simulate_gyro(t, p, np.random.default_rng(1), EXACT_GYRO)
    if motion is None:
        return odo.timestamps, fuse_odometry_gyro(odo.timestamps, ds, imu, t, p, np.random.default_rng(2), EXACT_GYRO)
    return odo.timestamps, fuse_odometry_gyro(odo.timestamps, ds, imu, t, p, np.random.default_rng(2), EXACT_GYRO,
                                              motion, np.random.default_rng(3))


def test_fusion_levels_towards_the_specific_force_under_acceleration():
    """With a perfect gyro the levelled pitch converges to -a/g (motion on) or stays the true 0 (off)."""
    a = 0.1
    t = np.arange(0.0, 150.0, 0.01)
    p = np.zeros((len(t), 6))
    p[:, 0] = 0.5 * a * t**2
    ot, on = _fuse_exact(t, p, MotionConfig(**QUIET))
    late = ot > 120  # 6 time constants of 20 s
    np.testing.assert_allclose(on.poses[late, 4], -np.arctan(a / GRAVITY), rtol=0.01)
    mid = np.argmin(np.abs(ot - 20.0))  # one time constant: 1 - 1/e of the way
    np.testing.assert_allclose(on.poses[mid, 4] / -np.arctan(a / GRAVITY), 1 - np.exp(-1), rtol=0.02)
    _, off = _fuse_exact(t, p, None)
    assert np.abs(off.poses[late, 4]).max() < 0.02 * np.arctan(a / GRAVITY) + np.deg2rad(0.01)


def test_fusion_in_a_steady_turn_follows_the_rotating_centripetal_error():
    """The centripetal reading is fixed in the body, the filter's tilt error in the world: in a
    turn at omega >> 1/tau the levelled tilt error settles at (v omega / g) / sqrt(1 + (omega tau)^2)."""
    v, r, tau = 1.15, 5.0, GyroConfig().level_time_constant
    t, p, _ = _circle_run(150.0, v=v, radius=r)
    ot, on = _fuse_exact(t, p, MotionConfig(**QUIET))
    late = ot > 120
    err = np.hypot(on.poses[late, 3], on.poses[late, 4])
    w = v / r
    np.testing.assert_allclose(err, np.arctan(v * w / GRAVITY) / np.sqrt(1 + (w * tau) ** 2), rtol=0.02)


# ---------------------------------------------------------------------------------------------
# 3. ride disturbance

SQUARE = [(0, 0), (60, 0), (60, 60), (0, 60), (0, 120)]  # three 90 deg corners


def _pulses(x, threshold):
    """(start, end) index pairs of the runs where |x| > threshold."""
    above = np.abs(x) > threshold
    e = np.diff(np.r_[0, above.astype(np.int8), 0])
    return np.c_[np.flatnonzero(e == 1), np.flatnonzero(e == -1)]


def test_kerb_ramps_at_every_corner_give_pitch_pulses_of_height_over_wheelbase():
    path = SmoothPath.through(SQUARE, speed=1.15, turn_slowdown=1.0)
    h, wb = 0.02, 0.5
    cfg = MotionConfig(ramp_share=1.0, ramp_height_m=(h, h), ramp_skew_deg=0.0, cobble_share=0.0,
                       grass_edges_per_km=0.0, wheelbase=wb)
    rd = RideDisturbance(cfg, path, path.duration, np.random.default_rng(0))
    assert len(corner_intervals(path, 30, 0.05)) == 3 and len(rd.ramps) == 6
    t = np.arange(0.0, path.duration, 0.01)
    off = rd.offsets(t)
    amp = np.arctan(h / wb)
    pulses = _pulses(off[:, 1], 0.5 * amp)
    assert len(pulses) == 6
    for (a, b), ramp, t_ramp in zip(pulses, rd.ramps, rd.ramp_times()):
        peak = off[a:b, 1][np.argmax(np.abs(off[a:b, 1]))]
        # Down (front drops first): nose down = + pitch; up: - pitch.
        np.testing.assert_allclose(peak, -np.sign(ramp.height) * amp, rtol=1e-6)
        assert t[a] <= t_ramp <= t[b]
        v = np.interp(t_ramp, t[1:], np.hypot(*np.diff(path.planar_at(t)[:, :2], axis=0).T) / 0.01)
        assert abs((b - a) * 0.01 - wb / v) < 0.05  # front to rear axle
    np.testing.assert_allclose(off[:, 0], 0.0, atol=1e-15)  # crossed square on: no roll
    # The ramps lie at the corners: one before each turn (down), one after (up).
    ci = corner_intervals(path, 30, 0.05)
    np.testing.assert_allclose([r.s for r in rd.ramps], np.c_[ci[:, 0] - 1.0, ci[:, 1] + 1.0].ravel())


def test_random_kerb_heights_and_skew_give_amplitudes_from_their_heights():
    path = SmoothPath.through(SQUARE * 3, speed=1.15, turn_slowdown=1.0)
    cfg = MotionConfig(ramp_share=0.7, cobble_share=0.0, grass_edges_per_km=0.0)
    rd = RideDisturbance(cfg, path, path.duration, np.random.default_rng(5))
    n_corners = len(corner_intervals(path, 30, 0.05))
    assert 0 < len(rd.ramps) < 2 * n_corners  # some corners are crossings, not all
    hs = np.array([r.height for r in rd.ramps])
    assert np.all((np.abs(hs) >= 0) & (np.abs(hs) <= 0.03))
    for ramp, t_r in zip(rd.ramps, rd.ramp_times()):
        tt = np.arange(t_r - 1.5, t_r + 1.5, 0.002)
        off = rd.offsets(tt)
        np.testing.assert_allclose(np.abs(off[:, 1]).max(), np.arctan(abs(ramp.height) / cfg.wheelbase), rtol=1e-3)
        # A skewed crossing: the left and right wheels meet the kerb apart: a roll pulse of (h/2)/track.
        if 2 * abs(ramp.skew) > cfg.ramp_length_m and abs(ramp.height) > 0.005:
            np.testing.assert_allclose(np.abs(off[:, 0]).max(), np.arctan(abs(ramp.height) / 2 / cfg.track), rtol=0.05)


def test_cobble_vibration_rms_on_cobbles_and_none_elsewhere():
    path = SmoothPath.through([(0, 0), (3000, 0)], speed=1.15)
    cfg = MotionConfig(ramp_share=0.0, grass_edges_per_km=0.0, cobble_share=0.3, cobble_rms_deg=0.5)
    rd = RideDisturbance(cfg, path, path.duration, np.random.default_rng(2))
    share = np.diff(rd.cobbles, axis=1).sum() / path.length
    assert 0.15 < share < 0.45  # ~25 stretches of 15-60 m: the share is an expectation
    t = np.arange(0.0, path.duration, 0.01)
    off = np.degrees(rd.offsets(t))
    on = rd.on_cobbles(path.s_at(t))
    rms = np.sqrt((off[on] ** 2).mean(axis=0))
    np.testing.assert_allclose(rms, 0.5, rtol=0.15)
    assert np.all(off[~on] == 0)
    # Band-limited: nearly all power inside the configured band.
    seg = off[on][:8192, 1]
    spec = np.abs(np.fft.rfft(seg)) ** 2
    f = np.fft.rfftfreq(len(seg), 0.01)
    lo, hi = cfg.cobble_band_hz
    assert spec[(f >= lo - 0.5) & (f <= hi + 0.5)].sum() > 0.9 * spec.sum()


def test_grass_edges_are_roll_steps_of_height_over_track():
    path = SmoothPath.through([(0, 0), (10000, 0)], speed=1.15)
    cfg = MotionConfig(ramp_share=0.0, cobble_share=0.0, grass_edges_per_km=4.0)
    rd = RideDisturbance(cfg, path, path.duration, np.random.default_rng(8))
    n = len(rd.grass_edges)
    assert abs(n - 40) < 3 * np.sqrt(40)  # Poisson, 4 per km over 10 km
    for a, b, side, h in rd.grass_edges:
        mid = np.interp(0.5 * (a + b), path.s, path.t_of_s)
        roll, pitch = rd.offsets(np.array([mid]))[0]
        np.testing.assert_allclose(roll, -side * np.arctan(h / cfg.track), rtol=1e-9)  # that side drops
        assert pitch == 0
        assert 0.01 <= h <= 0.03 and 2.0 <= b - a <= 10.0


def test_ride_is_a_fixed_function_of_time():
    path = SmoothPath.through(SQUARE * 2, speed=1.15, turn_slowdown=1.0)
    cfg = MotionConfig(ramp_share=1.0, cobble_share=0.3, grass_edges_per_km=20.0)
    short = RideDisturbance(cfg, path, 150.0, np.random.default_rng(3))
    long = RideDisturbance(cfg, path, path.duration, np.random.default_rng(3))
    t = np.arange(0.0, 150.0, 0.01)
    a, b = short.offsets(t), long.offsets(t)
    assert np.abs(a).max() > 0.01
    np.testing.assert_array_equal(a, b)
    # Per-line queries (any shape) give the same numbers as the dense sampling.
    lines = t[: 180 * 8].reshape(8, 180)
    np.testing.assert_array_equal(long.offsets(lines), b[: 180 * 8].reshape(8, 180, 2))
    poses = np.zeros((8, 180, 6))
    np.testing.assert_array_equal(long.apply(lines, poses)[..., 3:5], b[: 180 * 8].reshape(8, 180, 2))


def test_config_is_validated():
    with pytest.raises(ValueError, match="ramp_share"):
        MotionConfig(ramp_share=1.5)
    with pytest.raises(ValueError, match="grade_slip"):
        MotionConfig(grade_slip=-0.1)
    with pytest.raises(ValueError, match="ramp_length_m"):
        MotionConfig(ramp_length_m=0.6)


def test_accelerometer_and_slip_of_a_shorter_run_are_a_prefix():
    t, p, _ = _circle_run(60.0, radius=8.0, hilly=True)
    cfg = MotionConfig()
    long = accelerometer_tilt(t, p, np.random.default_rng(6), cfg)
    short = accelerometer_tilt(t[:3000], p[:3000], np.random.default_rng(6), cfg)
    np.testing.assert_array_equal(short, long[:3000])
    _, ds_long = simulate_wheel_odometry(t, p, np.random.default_rng(0), OdometryConfig(), cfg, np.random.default_rng(6))
    _, ds_short = simulate_wheel_odometry(t[:3001], p[:3001], np.random.default_rng(0), OdometryConfig(), cfg,
                                          np.random.default_rng(6))
    np.testing.assert_array_equal(ds_short, ds_long[: len(ds_short)])
