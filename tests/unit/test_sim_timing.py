"""Scanner timing: the beams' sweep inside a line; the host-stamped recorder's latency and jitter, the
synchronised recorder's residual stamp error and sweep compensation."""

import numpy as np
import pytest

from backend.hardware.scandrive import ScanDriveConfig
from backend.hardware.timing import ScanTiming, TimingConfig

CFG = ScanDriveConfig()
HOST = TimingConfig(recorder="host-stamped")


def _long_run(n_scans=200):
    """True line times of n_scans back-to-back scans, each scan's 180 lines in RawScan order."""
    return [i * CFG.scan_period + CFG.line_time_offsets() for i in range(n_scans)]


def _stamp_errors(timing, n_scans=200, seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([timing.stamp_lines(t, rng) - t for t in _long_run(n_scans)])


def test_beam_offsets_sweep_half_a_mirror_turn():
    dt = ScanTiming(TimingConfig(), np.random.default_rng(0)).beam_time_offsets(CFG)
    assert dt.shape == (CFG.n_lines, CFG.n_beams)
    np.testing.assert_array_equal(dt, np.broadcast_to(dt[0], dt.shape))  # every line alike
    assert dt[0, 0] == 0.0
    # 75 Hz mirror: 1 deg in 1 / (360 * 75) s = 37 us; the 181st beam 180 deg = 6.67 ms after the first.
    np.testing.assert_allclose(np.diff(dt[0]), 1.0 / (360 * 75.0))
    assert dt[0, -1] == pytest.approx(0.5 / 75.0)
    # ... during which the drive (180 deg per 1.2 s) turns on by about a degree.
    assert np.degrees(np.pi / CFG.scan_period * dt[0, -1]) == pytest.approx(1.0, abs=0.01)
    slower = ScanTiming(TimingConfig(mirror_rate_hz=37.5), np.random.default_rng(0)).beam_time_offsets(CFG)
    np.testing.assert_allclose(slower, 2 * dt)


def test_no_sweep_and_no_latency_change_nothing():
    cfg = TimingConfig(recorder="host-stamped", beam_sweep=False, latency_range_s=(0.0, 0.0), jitter_sigma_s=0.0)
    timing = ScanTiming(cfg, np.random.default_rng(0))
    assert timing.latency_s == 0.0
    np.testing.assert_array_equal(timing.beam_time_offsets(CFG), 0.0)
    t = 3 * CFG.scan_period + CFG.line_time_offsets()
    np.testing.assert_array_equal(timing.stamp_lines(t, np.random.default_rng(1)), t)


def test_latency_drawn_per_recording_inside_its_range():
    cfg = HOST
    lo, hi = cfg.latency_range_s
    a = ScanTiming(cfg, np.random.default_rng(4)).latency_s
    assert a == ScanTiming(cfg, np.random.default_rng(4)).latency_s  # fixed for a seed
    lat = np.array([ScanTiming(cfg, np.random.default_rng(s)).latency_s for s in range(3000)])
    assert np.all((lat >= lo) & (lat <= hi))
    # Uniform: mean in the middle, sigma (hi - lo) / sqrt 12.
    assert lat.mean() == pytest.approx((lo + hi) / 2, rel=0.02)
    assert lat.std() == pytest.approx((hi - lo) / np.sqrt(12), rel=0.1)
    fixed = ScanTiming(TimingConfig(recorder="host-stamped", latency_range_s=(0.02, 0.02)), np.random.default_rng(9))
    assert fixed.latency_s == 0.02


@pytest.mark.parametrize("sigma", [0.001, 0.002, 0.005])
def test_stamp_latency_and_jitter_statistics(sigma):
    timing = ScanTiming(TimingConfig(recorder="host-stamped", jitter_sigma_s=sigma), np.random.default_rng(11))
    err = _stamp_errors(timing)  # 36,000 lines
    assert err.mean() == pytest.approx(timing.latency_s, rel=0.1)
    assert err.std() == pytest.approx(sigma, rel=0.1)
    # Unbiased, tightly; the FIFO order (a line waits for a late predecessor) adds about 0.02 sigma at 5 ms.
    assert abs(err.mean() - timing.latency_s) < 4 * sigma / np.sqrt(len(err)) + 0.05 * sigma


def test_latency_is_constant_through_the_recording():
    """The latency belongs to the recording: the first scans and the last see the same one."""
    timing = ScanTiming(TimingConfig(recorder="host-stamped", jitter_sigma_s=0.002), np.random.default_rng(2))
    err = _stamp_errors(timing, n_scans=400).reshape(400, -1)
    first, last = err[:100].mean(), err[-100:].mean()
    assert abs(first - last) < 5 * 0.002 / np.sqrt(100 * 180)


def test_stamps_monotone_per_scanner_and_never_early():
    # Jitter far beyond the 13.3 ms line spacing: only the FIFO order keeps the stamps in order.
    timing = ScanTiming(TimingConfig(recorder="host-stamped", jitter_sigma_s=0.03), np.random.default_rng(3))
    rng = np.random.default_rng(5)
    for t in _long_run(20):
        st = timing.stamp_lines(t, rng)
        assert np.all(np.diff(st[:90]) >= 0) and np.all(np.diff(st[90:]) >= 0)
        assert np.all(st >= t)
    # The two scanners jitter independently (same true times, different stamps).
    st = ScanTiming(HOST, np.random.default_rng(3)).stamp_lines(_long_run(1)[0], rng)
    assert not np.array_equal(st[:90], st[90:])


def test_stamps_reproducible_from_the_scan_rng():
    timing = ScanTiming(TimingConfig(), np.random.default_rng(0))
    t = _long_run(1)[0]
    a = timing.stamp_lines(t, np.random.default_rng(42))
    b = timing.stamp_lines(t, np.random.default_rng(42))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, timing.stamp_lines(t, np.random.default_rng(43)))


def test_bad_config_is_refused():
    with pytest.raises(ValueError):
        TimingConfig(latency_range_s=(0.03, 0.01))
    with pytest.raises(ValueError):
        TimingConfig(jitter_sigma_s=-0.001)
    with pytest.raises(ValueError):
        TimingConfig(mirror_rate_hz=0.0)
    with pytest.raises(ValueError):
        ScanTiming(TimingConfig(), np.random.default_rng(0)).stamp_lines(np.zeros((2, 90)), np.random.default_rng(0))


# --- the synchronised recorder (the paper's RTS/ScanDrive) ---


def test_the_realistic_default_is_the_synchronised_recorder():
    from backend.hardware import realism

    assert TimingConfig().recorder == "synchronised"
    r = realism.profile("realistic")
    assert r.timing.recorder == "synchronised" and r.profile == "realistic"
    h = realism.profile("realistic-host-stamped")
    assert h.timing == HOST and h.profile == "realistic-host-stamped"
    assert realism.profile("realistic-host-stamped", "dynamics").profile == "realistic-host-stamped without dynamics"
    # the other sources are the realistic profile's
    assert {s: getattr(h, s) for s in realism.SOURCES if s != "timing"} == \
        {s: getattr(r, s) for s in realism.SOURCES if s != "timing"}


@pytest.mark.parametrize("sigma", [0.00002, 0.00005, 0.0005])
def test_synchronised_stamps_unbiased_with_the_residual_sync_sigma(sigma):
    timing = ScanTiming(TimingConfig(sync_sigma_s=sigma), np.random.default_rng(11))
    assert timing.latency_s == 0.0  # the synchronisation takes the telegram's latency out
    err = _stamp_errors(timing)  # 36,000 lines
    assert abs(err.mean()) < 4 * sigma / np.sqrt(len(err))
    assert err.std() == pytest.approx(sigma, rel=0.05)
    assert np.all(np.abs(err) < 6 * sigma)


def test_synchronised_stamps_stay_in_order_per_scanner():
    timing = ScanTiming(TimingConfig(sync_sigma_s=0.03), np.random.default_rng(3))
    rng = np.random.default_rng(5)
    for t in _long_run(20):
        st = timing.stamp_lines(t, rng)
        assert np.all(np.diff(st[:90]) >= 0) and np.all(np.diff(st[90:]) >= 0)


def test_no_sync_error_stamps_the_true_times():
    t = 3 * CFG.scan_period + CFG.line_time_offsets()
    st = ScanTiming(TimingConfig(sync_sigma_s=0.0), np.random.default_rng(0)).stamp_lines(t, np.random.default_rng(1))
    np.testing.assert_array_equal(st, t)


@pytest.mark.parametrize("residual", [0.0, 0.01, 0.25])
def test_recorder_beam_turn_is_the_drive_turn_less_the_residual(residual):
    timing = ScanTiming(TimingConfig(sweep_residual=residual), np.random.default_rng(0))
    dt = timing.beam_time_offsets(CFG)
    turn = timing.recorder_beam_turn(CFG)
    np.testing.assert_allclose(turn, (1 - residual) * np.pi / CFG.scan_period * dt)
    # the last beam: the drive's ~1 deg during a line, less the residual
    assert np.degrees(turn[0, -1]) == pytest.approx((1 - residual) * np.degrees(np.pi / 1.2 * 0.5 / 75.0))
    assert ScanTiming(HOST, np.random.default_rng(0)).recorder_beam_turn(CFG) is None
    assert ScanTiming(TimingConfig(beam_sweep=False), np.random.default_rng(0)).recorder_beam_turn(CFG) is None


def _azimuth_error_deg(beam_turn):
    """Azimuth (deg) of each assembled point minus that of the true beam, the robot standing still."""
    from backend.hardware.scandrive import RawScan, raw_to_points
    from backend.hardware.scanner_calibration import ScannerCalibration

    dt = ScanTiming(TimingConfig(), np.random.default_rng(0)).beam_time_offsets(CFG)
    ranges = np.full((CFG.n_lines, CFG.n_beams), 10.0, np.float32)
    raw = RawScan(0.0, CFG.line_time_offsets(), CFG.drive_angles(), ranges, None, CFG, beam_turn=beam_turn)
    pts, _ = raw_to_points(raw, keep_invalid=True)
    true = ScannerCalibration().sensor_rays(CFG, np.zeros((CFG.n_lines, 6)), dt)
    true_pts = true[..., :3] + true[..., 3:] * 10.0
    keep = np.abs(CFG.beam_elevations()) < np.deg2rad(80)  # away from the poles, where azimuth is ill-defined
    a = np.arctan2(pts[:, 1], pts[:, 0]).reshape(CFG.n_lines, CFG.n_beams)[:, keep]
    b = np.arctan2(true_pts[..., 1], true_pts[..., 0])[:, keep]
    return np.degrees(np.angle(np.exp(1j * (a - b)))), np.degrees(np.pi / CFG.scan_period * dt[:, keep])


@pytest.mark.parametrize("residual", [0.0, 0.01, 0.1])
def test_synchronised_points_keep_the_stated_fraction_of_the_sweep(residual):
    turn = ScanTiming(TimingConfig(sweep_residual=residual), np.random.default_rng(0)).recorder_beam_turn(CFG)
    err, full = _azimuth_error_deg(turn)
    np.testing.assert_allclose(err, -residual * full, atol=1e-4)  # float32 points at 10 m: ~1e-5 deg


def test_host_stamped_points_keep_the_whole_sweep():
    err, full = _azimuth_error_deg(None)
    np.testing.assert_allclose(err, -full, atol=1e-4)
    assert np.max(-err) == pytest.approx(np.degrees(np.pi / 1.2 * 0.5 / 75.0) * 170 / 180, rel=0.02)


def test_manifest_says_whether_the_points_hold_the_sweep():
    """The reference pipeline takes extra.line_sweep_s out of the points: 0 from the synchronised
    recorder (it compensated itself), absent (the mirror's 6.7 ms) from the host-stamped one."""
    from backend.hardware import realism
    from backend.hardware.simulate import SimulationConfig, simulate
    from backend.pipelines import reference as ref

    sync = simulate("campus-mini", seed=0, n_scans=2, with_scans=False,
                    config=SimulationConfig(realism=realism.profile("realistic")))
    assert sync.manifest.extra["line_sweep_s"] == 0.0
    assert ref.scanner_yaw(sync)["line_sweep"] == 0.0 and ref.line_sweep(sync) is None
    host = simulate("campus-mini", seed=0, n_scans=2, with_scans=False,
                    config=SimulationConfig(realism=realism.profile("realistic-host-stamped")))
    assert "line_sweep_s" not in host.manifest.extra
    assert ref.scanner_yaw(host)["line_sweep"] == pytest.approx(0.5 / 75.0) and ref.line_sweep(host) is not None
    notiming = simulate("campus-mini", seed=0, n_scans=2, with_scans=False,
                        config=SimulationConfig(realism=realism.profile("realistic", "timing")))
    assert "line_sweep_s" not in notiming.manifest.extra


def test_bad_recorder_settings_are_refused():
    with pytest.raises(ValueError, match="recorder"):
        TimingConfig(recorder="gps")
    with pytest.raises(ValueError, match="sweep_residual"):
        TimingConfig(sweep_residual=1.5)
    with pytest.raises(ValueError, match="sync_sigma_s"):
        TimingConfig(sync_sigma_s=-1e-6)
