"""The ScanDriveDuo model: geometry, point counts, skew, and motion compensation."""

import numpy as np
import pytest

from backend.algorithms import geometry
from backend.dataset import CLASS_GROUND, CLASS_WALL
from backend.hardware.scandrive import ScanDriveConfig, raw_to_points, simulate_raw_scan
from backend.hardware.world import Building, Terrain, build_world

CFG = ScanDriveConfig()


@pytest.fixture(scope="module")
def room():
    """A closed 30 x 20 m hall (walls 6 m high) on flat ground: every beam but the sky ones hits."""
    outline = np.array([[-15.0, -10.0], [15.0, -10.0], [15.0, 10.0], [-15.0, 10.0]])
    return build_world([Building(outline, 6.0)], Terrain(slope=(0.0, 0.0)), np.random.default_rng(0),
                       balcony_rate=0.0, porch_rate=0.0)


def test_geometry_counts_and_steps():
    assert CFG.n_beams_per_scan == 180 * 181 == 32580
    d = CFG.beam_directions()
    assert d.shape == (180, 181, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    az = np.degrees(np.unwrap(CFG.drive_angles()))
    np.testing.assert_allclose(np.diff(az), 2.0)
    el = np.degrees(CFG.beam_elevations())
    np.testing.assert_allclose(np.diff(el), 1.0)
    assert el[0] == -90 and el[-1] == 90
    t = CFG.line_time_offsets()
    assert t.max() < CFG.scan_period and len(np.unique(t)) == 90
    np.testing.assert_array_equal(t[:90], t[90:])  # the two scanners record at the same instant


def test_standing_scan_hits_and_counts(room):
    pose = np.array([1.0, -2.0, 0.0, 0.0, 0.0, 0.3])
    raw = simulate_raw_scan(room, np.tile(pose, (180, 1)), 0.0, np.random.default_rng(1), CFG)
    assert raw.ranges.shape == (180, 181) and raw.line_times.shape == (180,)
    # Beams steeper than asin(0.8 / 0.9) below the horizon see the floor closer than min_range
    # (the robot itself); beams above the walls' tops see the open sky. The rest all return.
    el = CFG.beam_elevations()
    floor_too_close = np.sin(-el) * CFG.min_range > CFG.mount_xyz[2]
    assert np.all(~raw.valid[:, floor_too_close])
    assert np.all(raw.valid[:, np.abs(np.degrees(el)) <= 10])  # walls and floor at every azimuth
    pts, mask = raw_to_points(raw)
    assert len(pts) == mask.sum() == raw.valid.sum() and pts.dtype == np.float32
    cls = raw.classes.reshape(-1)[mask]
    assert set(np.unique(cls)) == {CLASS_GROUND, CLASS_WALL}
    # Standing still: the points are the world seen from the pose (range noise 1 cm).
    world = geometry.transform_points(geometry.pose_to_matrix(pose), pts.astype(np.float64))
    assert np.median(_surface_distance(room, world)) < 0.02


def _surface_distance(world, pts):
    import open3d as o3d

    return world.scene().compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()


def _moving_poses(t, v=1.1, yaw_rate=0.25, start=(1.0, -2.0, 0.3)):
    """Constant forward speed and turn rate (a 4 km/h robot in a bend)."""
    x0, y0, yaw0 = start
    yaw = yaw0 + yaw_rate * t
    x = x0 + v / yaw_rate * (np.sin(yaw) - np.sin(yaw0))
    y = y0 - v / yaw_rate * (np.cos(yaw) - np.cos(yaw0))
    return np.stack([x, y, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), yaw], axis=1)


def test_motion_compensation_matches_standing_scan(room):
    t = CFG.line_time_offsets()
    poses = _moving_poses(t)
    ref = poses[0]
    moving = simulate_raw_scan(room, poses, 0.0, np.random.default_rng(2), CFG)
    standing = simulate_raw_scan(room, np.tile(ref, (180, 1)), 0.0, np.random.default_rng(3), CFG)
    T_ref = geometry.pose_to_matrix(ref)

    comp, mask = raw_to_points(moving, poses, ref)
    raw_pts, _ = raw_to_points(moving)  # assembled as if standing still: skewed
    still, mask_still = raw_to_points(standing)
    # Judge on the walls: a skewed floor point still lies on the (flat) floor.
    wall = moving.classes.reshape(-1)[mask] == CLASS_WALL
    comp_all, comp, raw_pts = comp, comp[wall], raw_pts[wall]
    still = still[standing.classes.reshape(-1)[mask_still] == CLASS_WALL]
    d_comp = _surface_distance(room, geometry.transform_points(T_ref, comp.astype(np.float64)))
    d_raw = _surface_distance(room, geometry.transform_points(T_ref, raw_pts.astype(np.float64)))
    d_still = _surface_distance(room, geometry.transform_points(T_ref, still.astype(np.float64)))
    noise = CFG.range_noise
    # Compensated: as good as the standing scan, within the range noise.
    assert np.median(d_comp) < 1.5 * noise and np.percentile(d_comp, 95) < 4 * noise
    assert abs(np.median(d_comp) - np.median(d_still)) < noise
    # Uncompensated: the skew (1.3 m and 17 deg over the scan) puts points far off the surfaces.
    assert np.median(d_raw) > 20 * noise
    # The first line (taken at the reference time) is the same in all three.
    comp_raw, _ = raw_to_points(moving)
    n0 = int(moving.valid[0].sum())
    np.testing.assert_allclose(comp_all[:n0], comp_raw[:n0], atol=1e-5)


def test_line_times_follow_the_scan_start(room):
    raw = simulate_raw_scan(room, np.zeros((180, 6)), 12.0, np.random.default_rng(0), CFG)
    assert raw.start_time == 12.0 and raw.line_times[0] == 12.0
    assert 12.0 < raw.line_times.max() < 13.2


def test_line_rotation_is_einsums_bit_for_bit_and_directions_are_a_copy():
    """The per-line rotation the scans are assembled with gives np.einsum's numbers exactly (the
    ideal profile's datasets stay byte-identical), and beam_directions hands out its own array."""
    from backend.hardware.scandrive import _rotate_lines

    rng = np.random.default_rng(3)
    poses = np.c_[rng.uniform(-300, 300, (180, 3)), rng.uniform(-np.pi, np.pi, (180, 3))]
    R = (geometry.pose_to_matrix(poses) @ CFG.mount_matrix())[:, :3, :3]  # strided, as in raw_to_points
    for v in (CFG.beam_directions(), CFG.beam_directions() * rng.uniform(0.9, 80.0, (180, 181, 1))):
        np.testing.assert_array_equal(_rotate_lines(R, v), np.einsum("lij,lbj->lbi", R, v))
    d = CFG.beam_directions()
    d[:] = 0.0  # a caller's copy: the next scan's directions are untouched
    assert np.allclose(np.linalg.norm(CFG.beam_directions(), axis=-1), 1.0)
