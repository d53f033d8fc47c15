"""Point cloud readers and writers: real uos data, frame conversions, malformed input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.algorithms import geometry
from backend.errors import FormatError
from backend.formats import pointclouds as pc
from backend.formats import uos_frame
from tests.conftest import real_file

RNG = np.random.default_rng(7)


def _write(path, text):
    path.write_text(text)
    return path


# ---------------------------------------------------------------- real data

def test_real_uos_scan_count_units_axes_and_pose():
    path = real_file("uos/scan000.3d")
    cloud = pc.read_pointcloud(path)
    assert cloud.source_format == "uos"
    assert len(cloud) == 81_360
    assert cloud.points.dtype == np.float32 and cloud.points.shape == (81_360, 3)
    assert cloud.intensity is None
    # First line is "10.1 0 0" (cm, uos): 10.1 cm along x_uos = our -y.
    np.testing.assert_allclose(cloud.points[0], [0.0, -0.101, 0.0], atol=1e-6)
    # Metres: a scan of a street/yard spans tens of metres, not thousands (cm) or 0.3 (dm).
    extent = np.ptp(cloud.points, axis=0)
    assert 10 < extent.max() < 100, extent
    # Our z is up: the lowest points near the scanner form a horizontal ground plane
    # below the sensor (a wall would give a horizontal normal).
    near = cloud.points[np.hypot(cloud.points[:, 0], cloud.points[:, 1]) < 4].astype(float)
    low = near[near[:, 2] < np.percentile(near[:, 2], 15)]
    normal = np.linalg.svd(low - low.mean(axis=0), full_matrices=False)[2][2]
    assert abs(normal[2]) > 0.98, normal
    assert -1.5 < np.median(low[:, 2]) < -0.1
    assert np.ptp(low[:, 0]) > 2 and np.ptp(low[:, 1]) > 2  # a plane, not a post
    np.testing.assert_allclose(cloud.pose, np.zeros(6), atol=1e-12)  # scan000.pose: 0 0 0 / -0 0 -0


def test_real_uos_describe():
    d = pc.describe_pointcloud(real_file("uos/scan000.3d"))
    assert d["format"] == "uos" and d["n_points"] == 81_360
    assert d["extent"]["min"][0] == pytest.approx(0.0, abs=1e-6)
    assert d["pose"] == pytest.approx([0.0] * 6)


def test_real_uos_pose_file_reads():
    np.testing.assert_allclose(pc.read_uos_pose(real_file("uos/scan000.pose")), np.zeros(6), atol=1e-12)


# ---------------------------------------------------------------- uos frame and pose convention

def test_uos_axes_mapping(tmp_path):
    p = _write(tmp_path / "scan001.3d", "100 200 300\n-50 0 10\n")
    c = pc.read_uos(p)
    # x_uos = -y, y_uos = z, z_uos = x (cm -> m)
    np.testing.assert_allclose(c.points, [[3.0, -1.0, 2.0], [0.1, 0.5, 0.0]], atol=1e-6)
    assert c.pose is None


def test_uos_header_line_skipped_and_intensity(tmp_path):
    p = _write(tmp_path / "scan002.3d", "360 x 225\n100 0 0 0.5\n0 100 0 0.25\n")
    c = pc.read_uos(p)
    assert len(c) == 2
    np.testing.assert_allclose(c.points, [[0, -1, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(c.intensity, [0.5, 0.25])
    assert c.meta["header"] == "360 x 225"


def _tdtk_euler_to_matrix4(rpos, theta):
    """3DTK's EulerToMatrix4 as written in globals.icc (column-major alignxf)."""
    sx, cx = math.sin(theta[0]), math.cos(theta[0])
    sy, cy = math.sin(theta[1]), math.cos(theta[1])
    sz, cz = math.sin(theta[2]), math.cos(theta[2])
    a = [cy * cz, sx * sy * cz + cx * sz, -cx * sy * cz + sx * sz, 0.0,
         -cy * sz, -sx * sy * sz + cx * cz, cx * sy * sz + sx * cz, 0.0,
         sy, -sx * cy, cx * cy, 0.0,
         rpos[0], rpos[1], rpos[2], 1.0]
    return np.array(a).reshape(4, 4).T  # column-major -> row-major matrix


def test_rot_xyz_matches_3dtk_and_inverts():
    for _ in range(50):
        theta = RNG.uniform(-np.pi, np.pi, 3) * [1, 0.49, 1]
        rpos = RNG.uniform(-500, 500, 3)
        np.testing.assert_allclose(uos_frame.uos_pose_to_matrix(rpos, theta), _tdtk_euler_to_matrix4(rpos, theta), atol=1e-12)
        np.testing.assert_allclose(uos_frame.rot_xyz(uos_frame.xyz_from_rot(uos_frame.rot_xyz(theta))),
                                   uos_frame.rot_xyz(theta), atol=1e-12)
    # gimbal lock: theta_y = 90 deg still reproduces the matrix
    theta = np.array([0.3, np.pi / 2, -0.2])
    np.testing.assert_allclose(uos_frame.rot_xyz(uos_frame.xyz_from_rot(uos_frame.rot_xyz(theta))),
                               uos_frame.rot_xyz(theta), atol=1e-9)


def test_uos_pose_conversion_transforms_points_consistently():
    """Converting scan points then applying our pose == applying the 3DTK pose in uos
    coordinates then converting: the conversion is the same rigid motion."""
    pts_uos = RNG.uniform(-1000, 1000, (20, 3))
    for _ in range(30):
        rpos = RNG.uniform(-5000, 5000, 3)
        theta = RNG.uniform(-np.pi, np.pi, 3)
        world_uos = pts_uos @ uos_frame.rot_xyz(theta).T + rpos
        pose = uos_frame.uos_pose_to_pose(rpos, theta)
        ours = geometry.transform_points(geometry.pose_to_matrix(pose), uos_frame.points_uos_to_ours(pts_uos))
        np.testing.assert_allclose(ours, uos_frame.points_uos_to_ours(world_uos), atol=1e-9)
        # proper rotation
        assert np.linalg.det(geometry.pose_to_matrix(pose)[:3, :3]) == pytest.approx(1.0)


def test_uos_pose_worked_examples():
    # theta_y = +90 deg turns z_uos (forward) to x_uos (right): a right turn, yaw -90 deg.
    np.testing.assert_allclose(uos_frame.uos_pose_to_pose([0, 0, 0], [0, np.pi / 2, 0]), [0, 0, 0, 0, 0, -np.pi / 2], atol=1e-12)
    # theta_x = +10 deg turns y_uos (up) towards z_uos (forward): nose down = positive pitch.
    np.testing.assert_allclose(uos_frame.uos_pose_to_pose([0, 0, 0], [np.radians(10), 0, 0]), [0, 0, 0, 0, np.radians(10), 0], atol=1e-12)
    # theta_z = +10 deg turns x_uos (right) towards y_uos (up): right side up = negative roll.
    np.testing.assert_allclose(uos_frame.uos_pose_to_pose([0, 0, 0], [0, 0, np.radians(10)]), [0, 0, 0, -np.radians(10), 0, 0], atol=1e-12)
    np.testing.assert_allclose(uos_frame.uos_pose_to_pose([100, 200, 300], [0, 0, 0]), [3, -1, 2, 0, 0, 0], atol=1e-12)


def test_uos_pose_file_round_trip(tmp_path):
    for k in range(20):
        pose = np.concatenate([RNG.uniform(-100, 100, 3), RNG.uniform(-np.pi, np.pi, 3) * [1, 0.45, 1]])
        p = pc.write_uos_pose(tmp_path / f"scan{k:03d}.pose", pose)
        back = pc.read_uos_pose(p)
        np.testing.assert_allclose(geometry.pose_to_matrix(back), geometry.pose_to_matrix(pose), atol=1e-7)


def test_uos_pose_file_is_in_degrees_and_cm(tmp_path):
    p = _write(tmp_path / "scan003.pose", "100 0 0\n0 90 0\n")
    np.testing.assert_allclose(pc.read_uos_pose(p), [0, -1, 0, 0, 0, -np.pi / 2], atol=1e-12)
    rpos, theta = pc.read_uos_pose_raw(p)
    assert list(rpos) == [100, 0, 0] and list(theta) == [0, 90, 0]


def test_uos_write_read_round_trip_with_pose(tmp_path):
    pts = RNG.uniform(-40, 40, (500, 3)).astype(np.float32)
    inten = RNG.uniform(0, 1, 500).astype(np.float32)
    pose = np.array([1.0, 2.0, 0.5, 0.01, -0.02, 1.2])
    out = pc.write_pointcloud(tmp_path / "scan007.3d", pts, intensity=inten, pose=pose)
    assert (tmp_path / "scan007.pose").is_file()
    c = pc.read_pointcloud(out)
    np.testing.assert_allclose(c.points, pts, atol=2e-6)
    np.testing.assert_allclose(c.intensity, inten, rtol=1e-5)
    np.testing.assert_allclose(c.pose, pose, atol=1e-8)


# ---------------------------------------------------------------- uos malformed input

@pytest.mark.parametrize("text, pattern", [
    ("1 2 3\n4 5 6\n7 8\n9 10 11\n", r"scan\.3d:3: 2 columns, expected 3"),
    ("1 2 3\n4 5 6\n7 8 x\n", r"scan\.3d:3: column 3: 'x' is not a number"),
    ("1 2 3\n4 5 6\n7 nan 9\n", r"scan\.3d:3: column 2: non-finite"),
    ("1 2 3\n4 5 6\ninf 8 9\n", r"scan\.3d:3: column 1: non-finite"),
    ("1 2 3\n4 5 6\n7 8", r"scan\.3d:3: 2 columns, expected 3 .*truncated"),
    ("1 2\n3 4\n", r"scan\.3d:1: 2 columns, expected at least 3$"),
    ("", r"scan\.3d: empty file"),
    ("360 x 225\n", r"scan\.3d: no point lines"),
    ("360 x 225\n1 2 3\n4 5 6 7\n", r"scan\.3d:3: 4 columns, expected 3"),
])
def test_uos_malformed_names_file_and_line(tmp_path, text, pattern):
    p = _write(tmp_path / "scan.3d", text)
    with pytest.raises(FormatError, match=pattern):
        pc.read_pointcloud(p)


@pytest.mark.parametrize("text, pattern", [
    ("0 0 0\n0 x 0\n", r"scan000\.pose:2: column 2: 'x' is not a number"),
    ("0 0 0\n0 0\n", r"scan000\.pose:2: truncated pose: 5 of 6"),
    ("0 0 0\n0 0 0 1\n", r"scan000\.pose:2: more than 6 numbers"),
    ("0 0 0\n0 0 nan\n", r"scan000\.pose:2: column 3: non-finite"),
    ("", r"scan000\.pose: empty pose file"),
])
def test_uos_pose_malformed(tmp_path, text, pattern):
    _write(tmp_path / "scan000.3d", "1 2 3\n")
    _write(tmp_path / "scan000.pose", text)
    with pytest.raises(FormatError, match=pattern):
        pc.read_pointcloud(tmp_path / "scan000.3d")


# ---------------------------------------------------------------- rts

def test_rts_scan_axes_units_and_invalid_flag(tmp_path):
    p = _write(tmp_path / "scan3d_0_5.3d",
               "1000 2000 3000 0 0 0\n"
               "500 500 500 16 0 0\n"      # 0x10: invalid, dropped
               "-1000 0 -500 3 7 7\n"
               "10 10 10 48 0 0\n")        # 0x30 has 0x10 set
    assert pc.detect_pointcloud_format(p) == "rts"
    c = pc.read_pointcloud(p)
    # z_uos = c1/10, x_uos = c2/10, y_uos = -c3/10 (cm) -> ours x = z_uos, y = -x_uos, z = y_uos (m)
    np.testing.assert_allclose(c.points, [[1.0, -2.0, -3.0], [-1.0, 0.0, 0.5]], atol=1e-6)
    assert c.meta == {"n_invalid": 2, "n_lines": 4}


@pytest.mark.parametrize("text, pattern", [
    ("1 2 3 0 0 0\n1 2 3 0 0\n", r"scan3d_0_1\.3d:2: 5 columns, expected 6"),
    ("1 2 3 0 0 0\n1 2 3 0.5 0 0\n", r"scan3d_0_1\.3d:2: column 4 \(type flag\): 0.5 is not an integer"),
    ("1 2 3 0 0 0\n\n1 2 y 0 0 0\n", r"scan3d_0_1\.3d:3: column 3"),
    ("", r"scan3d_0_1\.3d: empty file"),
])
def test_rts_scan_malformed(tmp_path, text, pattern):
    p = _write(tmp_path / "scan3d_0_1.3d", text)
    with pytest.raises(FormatError, match=pattern):
        pc.read_pointcloud(p)


def test_rts_odometry_columns(tmp_path):
    p = _write(tmp_path / pc.RTS_ODOMETRY_NAME,
               "10.0 3000 1000 2000 0 0 0\n"
               "11.5 0 0 0 0 0 1.5707963267948966\n"   # theta_y (column 7) = 90 deg
               "12.0 0 0 0 0 0.1 0\n")                 # theta_z (column 6) = 0.1 rad
    t = pc.read_rts_odometry(p)
    assert len(t) == 3 and list(t.indices) == [0, 1, 2]
    np.testing.assert_allclose(t.timestamps, [10.0, 11.5, 12.0])
    # position (z_uos, x_uos, y_uos) in mm -> rPos (100, 200, 300) cm -> ours (3, -1, 2) m
    np.testing.assert_allclose(t.poses[0], [3, -1, 2, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(t.poses[1], [0, 0, 0, 0, 0, -np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(t.poses[2], uos_frame.uos_pose_to_pose([0, 0, 0], [0, 0, 0.1]), atol=1e-12)
    assert t.poses[2][3] == pytest.approx(-0.1)  # theta_z is a roll about our x
    with pytest.raises(FormatError, match=r"odometry_0_sync_interpol\.dat:2: 6 columns, expected 7"):
        pc.read_rts_odometry(_write(tmp_path / pc.RTS_ODOMETRY_NAME, "1 2 3 4 5 6 7\n1 2 3 4 5 6\n"))


# ---------------------------------------------------------------- xyz

def test_xyz_round_trip_and_errors(tmp_path):
    pts = RNG.uniform(-20, 20, (100, 3))
    inten = RNG.uniform(0, 255, 100)
    p = pc.write_pointcloud(tmp_path / "c.xyz", pts, intensity=inten)
    c = pc.read_pointcloud(p)
    assert c.source_format == "xyz"
    np.testing.assert_allclose(c.points, pts, atol=2e-6)
    np.testing.assert_allclose(c.intensity, inten, rtol=1e-5)
    c3 = pc.read_xyz(_write(tmp_path / "d.xyz", "# comment\n1 2 3\n4 5 6\n"))
    np.testing.assert_allclose(c3.points, [[1, 2, 3], [4, 5, 6]]) and c3.intensity is None
    with pytest.raises(FormatError, match=r"e\.xyz:3: 3 columns, expected 4"):
        pc.read_xyz(_write(tmp_path / "e.xyz", "# x y z i\n1 2 3 4\n1 2 3\n"))
    with pytest.raises(FormatError, match=r"f\.xyz:2: column 1: '1,5' is not a number"):
        pc.read_xyz(_write(tmp_path / "f.xyz", "1 2 3\n1,5 2 3\n"))


def test_large_coordinates_go_to_offset(tmp_path):
    pts = np.array([[3548500.25, 5806400.5, 52.0], [3548510.75, 5806420.0, 55.5]])
    c = pc.read_xyz(_write(tmp_path / "geo.xyz", pc._rows(pts, ["%.3f"] * 3)))
    np.testing.assert_allclose(c.offset, [3548500, 5806400, 52])
    np.testing.assert_allclose(c.absolute_points(), pts, atol=1e-6)


# ---------------------------------------------------------------- PLY / PCD

@pytest.mark.parametrize("ext", ["ply", "pcd"])
def test_open3d_round_trip_with_intensity(tmp_path, ext):
    pts = RNG.uniform(-30, 30, (300, 3)).astype(np.float32)
    inten = RNG.uniform(0, 1, 300).astype(np.float32)
    p = pc.write_pointcloud(tmp_path / f"c.{ext}", pts, intensity=inten)
    c = pc.read_pointcloud(p)
    assert c.source_format == ext
    np.testing.assert_array_equal(c.points, pts)
    np.testing.assert_array_equal(c.intensity, inten)
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was renamed


_PLY_HEAD = "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


def test_ply_ascii_by_hand(tmp_path):
    c = pc.read_ply(_write(tmp_path / "a.ply", _PLY_HEAD + "1 2 3\n4 5 6\n7 8 9\n"))
    np.testing.assert_allclose(c.points, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])


@pytest.mark.parametrize("body, pattern", [
    ("1 2 3\n4 5\n7 8 9\n", r"a\.ply:10: 2 values, expected 3"),
    ("1 2 3\n4 5 q\n7 8 9\n", r"a\.ply:10: z: 'q' is not a number"),
    ("1 2 3\n4 5 6\n7 inf 9\n", r"a\.ply:11: y: non-finite"),
    ("1 2 3\n4 5 6\n", r"a\.ply:10: truncated: 2 of 3 vertex lines"),
])
def test_ply_ascii_malformed(tmp_path, body, pattern):
    with pytest.raises(FormatError, match=pattern):
        pc.read_pointcloud(_write(tmp_path / "a.ply", _PLY_HEAD + body))


def test_ply_header_and_binary_truncation(tmp_path):
    with pytest.raises(FormatError, match=r"b\.ply:1: not a PLY file"):
        pc.read_ply(_write(tmp_path / "b.ply", "hello\n"))
    with pytest.raises(FormatError, match=r"c\.ply:4: PLY header has no 'end_header'"):
        pc.read_ply(_write(tmp_path / "c.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"))
    p = pc.write_pointcloud(tmp_path / "d.ply", RNG.uniform(-1, 1, (50, 3)))
    data = p.read_bytes()
    p.write_bytes(data[:-100])
    with pytest.raises(FormatError, match=r"d\.ply: truncated"):
        pc.read_pointcloud(p)


_PCD_HEAD = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
             "WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n")


def test_pcd_ascii_nan_points_dropped(tmp_path):
    c = pc.read_pcd(_write(tmp_path / "a.pcd", _PCD_HEAD + "1 2 3 10\nnan nan nan 0\n4 5 6 20\n"))
    np.testing.assert_allclose(c.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(c.intensity, [10, 20])
    assert c.meta["n_nan"] == 1


@pytest.mark.parametrize("body, pattern", [
    ("1 2 3 10\n1 2 3\n4 5 6 20\n", r"a\.pcd:13: 3 values, expected 4"),
    ("1 2 3 10\n1 2 b 0\n4 5 6 20\n", r"a\.pcd:13: z: 'b' is not a number"),
    ("1 2 3 10\n1 2 3 0\n", r"a\.pcd:13: truncated: 2 of 3"),
    ("1 2 3 10\n1 inf 3 0\n4 5 6 7\n", r"a\.pcd:13: y: non-finite"),
])
def test_pcd_ascii_malformed(tmp_path, body, pattern):
    with pytest.raises(FormatError, match=pattern):
        pc.read_pointcloud(_write(tmp_path / "a.pcd", _PCD_HEAD + body))


def test_pcd_binary_truncated(tmp_path):
    p = pc.write_pointcloud(tmp_path / "b.pcd", RNG.uniform(-1, 1, (40, 3)))
    p.write_bytes(p.read_bytes()[:-30])
    with pytest.raises(FormatError, match=r"b\.pcd: truncated"):
        pc.read_pointcloud(p)
    with pytest.raises(FormatError, match=r"c\.pcd.*no DATA line"):
        pc.read_pcd(_write(tmp_path / "c.pcd", "garbage\n"))


# ---------------------------------------------------------------- LAS / LAZ

def test_las_round_trip_mm_and_intensity(tmp_path):
    pts = RNG.uniform(-50, 50, (200, 3))
    inten = RNG.integers(0, 60000, 200).astype(float)
    p = pc.write_pointcloud(tmp_path / "c.las", pts, intensity=inten)
    c = pc.read_pointcloud(p)
    assert c.source_format == "las"
    np.testing.assert_allclose(c.points, pts, atol=6e-4)  # 1 mm grid + float32
    np.testing.assert_array_equal(c.intensity, inten)


def test_laz_read_and_georeferenced_offset(tmp_path):
    import laspy

    from tests.conftest import require

    if not laspy.LazBackend.detect_available():
        require("no LAZ backend (lazrs or laszip) installed for laspy")
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array([3548000.0, 5806000.0, 0.0])
    las = laspy.LasData(header)
    xyz = np.array([[3548500.12, 5806400.34, 55.0], [3548600.0, 5806500.0, 60.25]])
    las.x, las.y, las.z = xyz.T
    las.write(str(tmp_path / "g.laz"))
    c = pc.read_pointcloud(tmp_path / "g.laz")
    assert c.source_format == "laz" and len(c) == 2
    assert c.offset is not None
    np.testing.assert_allclose(c.absolute_points(), xyz, atol=1e-3)
    assert np.abs(c.points).max() < 1000  # relative coordinates keep float32 precision


def test_las_truncated_and_garbage(tmp_path):
    p = pc.write_pointcloud(tmp_path / "t.las", RNG.uniform(-5, 5, (100, 3)))
    p.write_bytes(p.read_bytes()[:-28 * 5])  # point format 1 records are 28 bytes
    with pytest.raises(FormatError, match=r"t\.las: truncated: 95 of 100 point records"):
        pc.read_pointcloud(p)
    p.write_bytes(p.read_bytes()[:-7])
    with pytest.raises(FormatError, match=r"t\.las: laspy could not read"):
        pc.read_pointcloud(p)
    with pytest.raises(FormatError, match=r"g\.las: laspy could not read"):
        pc.read_pointcloud(_write(tmp_path / "g.las", "not a las file\n"))


# ---------------------------------------------------------------- detection, writing rules

def test_detect_pointcloud_format(tmp_path):
    assert pc.detect_pointcloud_format("scan000.3d") == "uos"
    assert pc.detect_pointcloud_format("scan3d_0_12.3d") == "rts"
    for ext in ("xyz", "ply", "pcd", "las", "laz"):
        assert pc.detect_pointcloud_format(f"a.{ext}") == ext
    assert pc.detect_pointcloud_format("a.txt") is None
    assert pc.detect_pointcloud_format(tmp_path) is None
    src = pc.write_pointcloud(tmp_path / "x.ply", np.zeros((2, 3)))
    (tmp_path / "x.bin").write_bytes(src.read_bytes())
    assert pc.detect_pointcloud_format(tmp_path / "x.bin") == "ply"
    with pytest.raises(FormatError, match="unknown point cloud format"):
        pc.read_pointcloud(_write(tmp_path / "a.txt", "1 2 3\n"))


def test_writers_refuse_bad_input_and_leave_nothing(tmp_path):
    pts = np.array([[0.0, 1.0, np.nan]])
    with pytest.raises(ValueError, match="non-finite"):
        pc.write_pointcloud(tmp_path / "bad.xyz", pts)
    with pytest.raises(ValueError, match="cannot write"):
        pc.write_pointcloud(tmp_path / "bad.laz", np.zeros((1, 3)))
    assert list(tmp_path.iterdir()) == []


def test_write_pointcloud_accepts_pointcloud(tmp_path):
    src = pc.PointCloud(np.array([[1.0, 2.0, 3.0]]), np.array([5.0]), np.array([1, 2, 3, 0, 0, 0.5]), "x",
                        offset=np.array([1000.0, 2000.0, 0.0]))
    c = pc.read_pointcloud(pc.write_pointcloud(tmp_path / "scan001.3d", src))
    np.testing.assert_allclose(c.points, [[1001, 2002, 3]], atol=1e-4)
    np.testing.assert_allclose(c.pose, src.pose, atol=1e-9)
    np.testing.assert_allclose(c.intensity, [5.0])
