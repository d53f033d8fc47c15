"""The simulated campus: determinism, what a dataset holds, the map's survey noise."""

import numpy as np
import pytest

from backend.dataset import CLASS_GROUND, CLASS_OTHER, CLASS_WALL
from backend.hardware import campus
from backend.hardware.simulate import SimulationConfig, simulate


@pytest.fixture(scope="module")
def mini3():
    return simulate("campus-mini", seed=7, n_scans=3)


def _arrays(ds):
    out = {"t": ds.scan_timestamps, "pts": ds.scans.points, "off": ds.scans.offsets, "cls": ds.scans.classes,
           "odo": ds.odometry.poses, "og": ds.odometry_gyro.poses, "imu": ds.imu.angular_velocity,
           "gps": ds.gps.xy, "q": ds.gps.quality, "map": ds.map.segments, "truth": ds.truth.poses}
    return {k: np.ascontiguousarray(v).tobytes() for k, v in out.items()}


def test_same_seed_same_bytes(mini3):
    again = simulate("campus-mini", seed=7, n_scans=3)
    assert _arrays(again) == _arrays(mini3)
    other = simulate("campus-mini", seed=8, n_scans=3)
    a, b = _arrays(other), _arrays(mini3)
    assert a["pts"] != b["pts"] and a["odo"] != b["odo"] and a["gps"] != b["gps"]
    assert a["map"] == b["map"] and a["truth"] == b["truth"]  # one fixed world, one path


def test_dataset_contents(mini3):
    ds = mini3
    ds.validate()
    m = ds.manifest
    assert m.n_scans == 3 and m.simulated and m.extra["points_per_scan"] == 32580
    # The synchronised recorder's stamps: 1.2 s apart, off by the residual sync error only (50 us sigma).
    late = ds.scan_timestamps - np.array([0.0, 1.2, 2.4])
    assert np.all(np.abs(late) < 0.0003) and np.any(late != 0)
    np.testing.assert_array_equal(ds.truth.timestamps, ds.scan_timestamps)
    ideal = simulate("campus-mini", seed=7, n_scans=3, config=SimulationConfig.ideal())
    np.testing.assert_allclose(ideal.scan_timestamps, [0.0, 1.2, 2.4])
    counts = np.diff(ds.scans.offsets)
    assert np.all((counts > 5000) & (counts <= 32580))
    assert set(np.unique(ds.scans.classes)) == {CLASS_GROUND, CLASS_WALL, CLASS_OTHER}
    assert np.allclose(ds.odometry.timestamps[1] - ds.odometry.timestamps[0], 0.1)
    assert np.allclose(ds.imu.timestamps[1] - ds.imu.timestamps[0], 0.01)
    assert np.allclose(np.diff(ds.gps.timestamps), 1.0)
    assert ds.truth.poses.shape == (3, 6) and np.all(ds.truth.indices == np.arange(3))
    # Ground points lie around z = -0.8 m (the scanner is mounted 0.8 m above the ground frame).
    g = ds.scans[0][ds.scans.classes_of(0) == CLASS_GROUND]
    near = np.linalg.norm(g[:, :2], axis=1) < 5
    assert abs(np.median(g[near, 2])) < 0.15


def test_shorter_run_is_a_prefix(mini3):
    two = simulate("campus-mini", seed=7, n_scans=2)
    np.testing.assert_array_equal(two.scans.points, mini3.scans.points[: mini3.scans.offsets[2]])
    np.testing.assert_array_equal(two.odometry.poses, mini3.odometry.poses[: len(two.odometry)])


def test_campus_world_and_map_noise():
    world, layout = campus.campus_world()
    m = world.reference_map
    assert len(layout.buildings) == 28 and 380 <= len(m.segments) <= 480
    true = np.concatenate([np.c_[b.outline, np.roll(b.outline, -1, axis=0)] for b in layout.buildings])
    d = np.hypot(m.segments[:, 0] - true[:, 0], m.segments[:, 1] - true[:, 1])
    assert d.max() <= 0.04 + 1e-12 and d.mean() > 0.01  # survey noise up to 4 cm
    # Joined corners stay joined: each segment starts where the previous one ended.
    for bid in np.unique(m.building_ids):
        s = m.segments[m.building_ids == bid]
        np.testing.assert_allclose(s[1:, :2], s[:-1, 2:])
    assert len(m.building_heights) == 28 and np.all((m.building_heights >= 8) & (m.building_heights <= 22))


def test_campus_path_has_the_papers_shape():
    p = campus.campus_path()
    t = np.arange(campus.CAMPUS_SCANS) * campus.SCAN_PERIOD
    assert p.duration > t[-1] + campus.SCAN_PERIOD
    s = p.s_at(t)
    assert 1150 < s[-1] < 1300
    v = np.diff(s) / campus.SCAN_PERIOD
    assert v.max() <= 6 / 3.6 and 3.5 / 3.6 < np.median(v) < 4.5 / 3.6
    # The last loop returns over the hill: its elevation change is on the path after scan 700.
    z = campus.campus_terrain().height(*p.planar_at(t)[:, :2].T)
    assert z[700:].max() - z[700:].min() > 3.5 and z[:650].max() - z[:650].min() < 2.5


def _truth_loops(xy, gap=20, dist=5.0):
    """(scan, earlier scan, 2D distance) for every scan within dist of a scan >= gap before it (1-based)."""
    out = []
    for i in range(gap + 1, len(xy)):
        d = np.hypot(*(xy[: i - gap] - xy[i]).T)
        j = int(d.argmin())
        if d[j] < dist:
            out.append((i + 1, j + 1, float(d[j])))
    return out


def test_campus_route_closes_the_papers_loops():
    # The paper: LUM closes loops at ~100, 300-400 and 600-700; the last loop (after 700)
    # comes back after an elevation change. In the truth: where the route passes within 5 m
    # (2D) of an earlier scan.
    p, terrain = campus.campus_path(), campus.campus_terrain()
    t = np.arange(campus.CAMPUS_SCANS) * campus.SCAN_PERIOD
    P = p.poses_at(t, terrain)
    loops = _truth_loops(P[:, :2])
    scans = np.array([i for i, _, _ in loops])
    assert ((90 <= scans) & (scans <= 105)).any() and ((300 <= scans) & (scans <= 400)).any()
    loop4 = [(i, j, d) for i, j, d in loops if 600 <= i <= 700]
    assert loop4 and min(d for _, _, d in loop4) < 2.0  # the north loop's return passes the old corner
    last = [(i, j, d) for i, j, d in loops if i > 700]
    assert len(last) >= 20 and all(j > 650 for _, j, _ in last)  # the street of scans ~680-705, driven again
    # ... on the other lane: a few metres apart in the plane, at the same height (the same ground) ...
    assert all(2.5 < d < 4.5 for _, _, d in last[5:])
    i0, j0 = last[0][0], last[0][1]
    # ... after climbing the hill and coming down again in between.
    z = P[:, 2]
    assert z[j0:i0].max() - z[j0 - 1] > 3.0 and abs(z[i0 - 1] - z[j0 - 1]) < 1.0
    assert set(scans) <= set(range(94, 103)) | set(range(350, 445)) | set(range(655, 670)) | set(range(895, 925))


def test_campus_world_is_built_along_the_streets_and_the_route_keeps_clear_of_it():
    from scipy.spatial import cKDTree

    world, layout = campus.campus_world()
    route, streets = layout.path, layout.streets
    t = np.arange(campus.CAMPUS_SCANS) * campus.SCAN_PERIOD
    # The route is the street network's first part up to scan ~567 (the world and the scans up
    # to there are the first simulator's), then leaves it only by a footpath.
    same = np.all(route.poses_at(t, layout.terrain) == streets.poses_at(t, layout.terrain), axis=1)
    assert same[:560].all() and not same.all()
    xy = route.xy[::4]
    walls = np.concatenate([np.linspace(b.outline, np.roll(b.outline, -1, axis=0), 20).reshape(-1, 2)
                            for b in world.buildings if b.outline is not None])
    assert cKDTree(walls).query(xy)[0].min() > 2.0
    v, _ = world.other.arrays()
    above = v[:, 2] - layout.terrain.height(v[:, 0], v[:, 1])
    clutter = v[(above > 0.1) & (above < 2.5), :2]  # trunks, cars, hedges, posts at the robot's height
    assert cKDTree(clutter).query(xy)[0].min() > 1.0


@pytest.fixture(scope="module")
def mini3_ideal():
    return simulate("campus-mini", seed=7, n_scans=3, config=SimulationConfig.ideal())


def test_raw_scan_reproduces_the_dataset_scan(mini3, mini3_ideal):
    from backend.hardware.scandrive import raw_to_points
    from backend.hardware.simulate import raw_scan

    # The ideal scanner (nominal calibration, instantaneous lines): compensated with the true
    # poses, the points agree with the dataset's (made with OdometryGyro's estimate of the same
    # motion) to well under a centimetre or so.
    raw, line_poses = raw_scan("campus-mini", 7, 2, SimulationConfig.ideal())
    assert raw.ranges.shape == (180, 181) and raw.start_time == 2.4
    exact, _ = raw_to_points(raw, line_poses, mini3_ideal.truth.poses[2])
    stored = mini3_ideal.scans[2]
    assert exact.shape == stored.shape
    d = np.linalg.norm(exact - stored, axis=1)
    assert np.median(d) < 0.01 and np.percentile(d, 99) < 0.1
    # The realistic scanner: raw_scan gives the very ranges the dataset was made from, but the
    # nominal geometry no longer assembles them exactly (miscalibration, line sweep, stamps).
    raw, line_poses = raw_scan("campus-mini", 7, 2)
    pts, _ = raw_to_points(raw, mini3.odometry_gyro.at_times(np.r_[raw.line_times[0], raw.line_times])[1:],
                           mini3.odometry_gyro.at_times(raw.line_times[:1])[0])
    np.testing.assert_allclose(pts, mini3.scans[2], atol=1e-5)
    exact, _ = raw_to_points(raw, line_poses, mini3.truth.poses[2])
    assert np.percentile(np.linalg.norm(exact - mini3.scans[2], axis=1), 99) > 0.01


def test_raw_scan_reuses_the_runs_recording():
    """Scans of one run share its world, motion and moving objects (a DynamicWorld is built once),
    and a reused recording gives the same scan as a fresh one."""
    from backend.hardware import simulate as sim

    first, _ = sim.raw_scan("campus-mini", 7, 1)
    dyn = sim._recording("campus-mini", 7, SimulationConfig())[2].dynamic
    again, _ = sim.raw_scan("campus-mini", 7, 1, SimulationConfig())  # an equal config: the same recording
    assert sim._recording("campus-mini", 7, SimulationConfig())[2].dynamic is dyn
    np.testing.assert_array_equal(first.ranges, again.ranges)
    sim.raw_scan("campus-mini", 8, 1)  # another run replaces it
    assert sim._recording("campus-mini", 7, SimulationConfig())[2].dynamic is not dyn
    fresh, _ = sim.raw_scan("campus-mini", 7, 1)
    np.testing.assert_array_equal(first.ranges, fresh.ranges)


def test_poses_at_times_from_the_nearby_samples_are_the_whole_trajectorys(mini3):
    """The motion compensation interpolates OdometryGyro from the samples around a scan only:
    the same numbers as from the whole trajectory, at its ends, on its samples and between them."""
    from backend.hardware.simulate import _at_times_near

    og = mini3.odometry_gyro
    ts = og.timestamps
    for t in (np.linspace(-1.0, 0.5, 7), ts[3:9].copy(), np.r_[ts[10], 0.5 * (ts[10] + ts[11]), ts[11]],
              np.linspace(ts[-1] - 0.4, ts[-1] + 2.0, 9), 1.2 + SimulationConfig().scanner.line_time_offsets()):
        np.testing.assert_array_equal(_at_times_near(og, t), og.at_times(t))


def test_body_vibration_has_its_rms_and_band():
    from backend.hardware.vibration import BodyVibration, VibrationConfig

    vib = BodyVibration(VibrationConfig(rms_deg=0.5, band_hz=(1.0, 6.0)), np.random.default_rng(3))
    t = np.arange(0.0, 600.0, 0.01)
    off = np.degrees(vib.offsets(t))
    assert off.shape == (len(t), 2)
    np.testing.assert_allclose(off.std(axis=0), 0.5, rtol=0.2)
    power = np.abs(np.fft.rfft(off, axis=0)) ** 2
    f = np.fft.rfftfreq(len(t), 0.01)
    inside = (f >= 1.0) & (f <= 6.0)
    assert np.all(power[inside].sum(0) / power.sum(0) > 0.99)
    # A fixed function of time: the same times give the same jitter, in any batch.
    np.testing.assert_array_equal(vib.offsets(t[1000:1010]), vib.offsets(t)[1000:1010])
    poses = np.zeros((3, 6))
    assert vib.apply(t[:3], poses) is not poses and np.all(poses == 0)
    with pytest.raises(ValueError, match="rms_deg"):
        VibrationConfig(rms_deg=-1.0)
    with pytest.raises(ValueError, match="band_hz"):
        VibrationConfig(rms_deg=1.0, band_hz=(6.0, 1.0))


def test_vibration_tilts_the_truth_and_warps_the_scans(mini3_ideal):
    from backend.hardware.scandrive import raw_to_points
    from backend.hardware.simulate import VibrationConfig, raw_scan

    mini3 = mini3_ideal
    cfg = SimulationConfig.ideal(vibration=VibrationConfig(rms_deg=1.0))
    shaken = simulate("campus-mini", seed=7, n_scans=3, config=cfg)
    d = shaken.truth.poses - mini3.truth.poses
    np.testing.assert_array_equal(d[:, [0, 1, 2, 5]], 0.0)  # the path is the same; only the body tilts
    assert np.abs(d[:, 3:5]).max() > np.radians(0.1)
    assert shaken.manifest.extra["vibration"]["rms_deg"] == 1.0 and "vibration" not in mini3.manifest.extra
    # OdometryGyro at 10 Hz follows little of the jitter: the motion-compensated scan is warped
    # against the exact compensation, where the smooth ride agrees to < 0.1 m (raw_scan test).
    raw, line_poses = raw_scan("campus-mini", 7, 2, cfg)
    exact, _ = raw_to_points(raw, line_poses, shaken.truth.poses[2])
    err = np.linalg.norm(exact - shaken.scans[2], axis=1)
    assert np.percentile(err, 99) > 0.1
    two = simulate("campus-mini", seed=7, n_scans=2, config=cfg)
    np.testing.assert_array_equal(two.scans.points, shaken.scans.points[: shaken.scans.offsets[2]])
