"""Odometry, gyro, OdometryGyro and GPS error models."""

import numpy as np

from backend.hardware.gps import GpsConfig, gps_fixes, simulate_gps_errors
from backend.hardware.odometry import (
    GyroConfig,
    OdometryConfig,
    fuse_odometry_gyro,
    simulate_gyro,
    simulate_wheel_odometry,
)


def _circle_run(duration=300.0, v=1.1, radius=20.0):
    t = np.arange(0.0, duration, 0.01)
    yaw = v / radius * t
    poses = np.zeros((len(t), 6))
    poses[:, 0] = radius * np.sin(yaw)
    poses[:, 1] = radius * (1 - np.cos(yaw))
    poses[:, 5] = np.angle(np.exp(1j * yaw))
    return t, poses, yaw


def test_perfect_wheels_follow_the_truth():
    t, p, yaw = _circle_run(60.0)
    cfg = OdometryConfig(radius_error_left=0, radius_error_right=0, track_width_error=0, slip_noise=0, turn_slip=0)
    odo, ds = simulate_wheel_odometry(t, p, np.random.default_rng(0), cfg)
    assert odo.timestamps[1] - odo.timestamps[0] == 0.1 and np.all(odo.poses[:, 2:5] == 0)
    truth = np.interp(odo.timestamps, t, yaw)
    np.testing.assert_allclose(np.unwrap(odo.poses[:, 5]), truth, atol=1e-6)
    np.testing.assert_allclose(ds.sum(), 1.1 * odo.timestamps[-1], rtol=1e-3)


def test_track_width_error_scales_the_turns():
    t, p, yaw = _circle_run(120.0)
    cfg = OdometryConfig(radius_error_left=0, radius_error_right=0, track_width_error=0.05, slip_noise=0, turn_slip=0)
    odo, _ = simulate_wheel_odometry(t, p, np.random.default_rng(0), cfg)
    turned = np.unwrap(odo.poses[:, 5])[-1]
    np.testing.assert_allclose(turned, np.interp(odo.timestamps[-1], t, yaw) / 1.05, rtol=1e-3)


def test_gyro_bias_drifts_yaw_and_fusion_beats_wheels():
    t, p, yaw = _circle_run(150.0)
    imu = simulate_gyro(t, p, np.random.default_rng(1), GyroConfig())
    true_rate = 1.1 / 20.0
    bias = np.median(imu.angular_velocity[:, 2]) - true_rate
    assert 0.5 * np.deg2rad(0.022) < abs(bias) < 2 * np.deg2rad(0.022)
    odo, ds = simulate_wheel_odometry(t, p, np.random.default_rng(2), OdometryConfig())
    og = fuse_odometry_gyro(odo.timestamps, ds, imu, t, p, np.random.default_rng(3))
    truth_yaw = np.interp(odo.timestamps, t, yaw)
    e_wheels = np.abs(np.unwrap(odo.poses[:, 5]) - truth_yaw)[-1]
    e_gyro = np.abs(np.unwrap(og.poses[:, 5]) - truth_yaw)[-1]
    assert e_gyro < e_wheels
    assert np.degrees(e_gyro) < 10  # 150 s at ~0.02-0.04 deg/s


def test_gps_errors_grow_near_buildings():
    t = np.arange(2000.0)
    open_sky = simulate_gps_errors(t, np.zeros(len(t)), np.random.default_rng(0))
    street = simulate_gps_errors(t, np.full(len(t), 0.6), np.random.default_rng(0))
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
    assert rms(open_sky[0]) < 5.0
    assert rms(street[0]) > 3 * rms(open_sky[0])
    assert open_sky[2].all() and not street[2].all()  # outages only where the sky is blocked
    assert np.median(street[3]) > np.median(open_sky[3])  # HDOP


def test_gps_round_trip_through_nmea():
    t = np.arange(0.0, 30.0)
    xyz = np.c_[np.linspace(0, 30, 30), np.linspace(5, -5, 30), np.zeros(30)]
    blockage = np.r_[np.zeros(20), np.full(10, 0.95)]
    g = gps_fixes(t, xyz, blockage, np.random.default_rng(4), GpsConfig())
    np.testing.assert_allclose(g.timestamps, t)
    ok = g.quality > 0
    assert ok[:20].all() and np.isnan(g.xy[~ok]).all()
    err = np.hypot(*(g.xy[ok] - xyz[ok, :2]).T)
    assert err[:20].max() < 15 and 36.0 < g.latlon[0, 0] < 60 and 0 < g.latlon[0, 1] < 20
