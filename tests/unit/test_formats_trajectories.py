"""Trajectory readers and writers: TUM (real files), KITTI, CSV, 3DTK folders, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.algorithms import geometry
from backend.algorithms.trajectory import Trajectory
from backend.errors import FormatError
from backend.formats import pointclouds as pc
from backend.formats import trajectories as tr
from backend.formats import uos_frame
from tests.conftest import real_file

RNG = np.random.default_rng(11)
TUM_FILES = ["freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt",
             "fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt"]


def _write(path, text):
    path.write_text(text)
    return path


def _random_traj(n=25, indices=True, name="r"):
    poses = np.column_stack([RNG.uniform(-50, 50, (n, 3)), RNG.uniform(-np.pi, np.pi, n),
                             RNG.uniform(-1.4, 1.4, n), RNG.uniform(-np.pi, np.pi, n)])
    ts = np.cumsum(RNG.uniform(0.05, 0.2, n)) + 1.3e9
    return Trajectory(ts, poses, np.arange(3, 3 + n) if indices else None, name=name)


def _same_poses(a, b, atol=1e-7):
    np.testing.assert_allclose(geometry.pose_to_matrix(a), geometry.pose_to_matrix(b), atol=atol)


# ---------------------------------------------------------------- TUM, real files

@pytest.mark.parametrize("name", TUM_FILES)
def test_real_tum_counts_and_poses_match_raw_text(name):
    path = real_file(f"trajectories/{name}")
    raw = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    traj = tr.read_trajectory(path)
    assert tr.detect_trajectory_format(path) == "tum"
    assert len(traj) == len(raw) and traj.indices is None
    for k in (0, 1, len(raw) // 2, len(raw) - 1):
        vals = [float(v) for v in raw[k]]
        assert traj.timestamps[k] == vals[0]
        np.testing.assert_allclose(traj.xyz[k], vals[1:4])
        # scipy's quaternions are (x, y, z, w) too: an independent check of the parsing
        R = Rotation.from_quat(vals[4:8]).as_matrix()
        np.testing.assert_allclose(traj.matrices()[k, :3, :3], R, atol=1e-9)


def test_real_tum_groundtruth_count():
    traj = tr.read_tum(real_file("trajectories/freiburg1_xyz-groundtruth.txt"))
    assert len(traj) == 3000  # the file has 3 comment lines and 3000 poses
    assert traj.timestamps[0] == pytest.approx(1305031098.6659)
    d = tr.describe_trajectory(real_file("trajectories/freiburg1_xyz-groundtruth.txt"))
    assert d["format"] == "tum" and d["n_poses"] == 3000
    assert d["duration"] == pytest.approx(1305031128.7555 - 1305031098.6659, abs=1e-3)
    assert d["extent"]["min"][0] < d["extent"]["max"][0]


def test_tum_round_trip(tmp_path):
    t = _random_traj(indices=False)
    p = tr.write_trajectory(t, tmp_path / "t.txt")
    back = tr.read_trajectory(p)
    np.testing.assert_allclose(back.timestamps, t.timestamps, atol=1e-6)
    _same_poses(back.poses, t.poses)


@pytest.mark.parametrize("text, pattern", [
    ("# c\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", r"t\.txt:3: 7 columns, expected 8"),
    ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 one\n", r"t\.txt:2: column 8: 'one' is not a number"),
    ("1 0 0 0 0 0 0 1\n2 0 nan 0 0 0 0 1\n", r"t\.txt:2: column 3: non-finite"),
    ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 0\n", r"t\.txt:2: quaternion .* is zero"),
    ("1 0 0 0 0 0 0 1\n2 0 0 0 0", r"t\.txt:2: 5 columns, expected 8 .*truncated"),
    ("", r"t\.txt: empty file"),
    ("# only a comment\n", r"t\.txt: no pose lines"),
])
def test_tum_malformed(tmp_path, text, pattern):
    with pytest.raises(FormatError, match=pattern):
        tr.read_trajectory(_write(tmp_path / "t.txt", text), "tum")


# ---------------------------------------------------------------- KITTI

def test_kitti_round_trip_and_times(tmp_path):
    t = _random_traj()
    p = tr.write_trajectory(t, tmp_path / "00.kitti", times=tmp_path / "times.txt")
    back = tr.read_trajectory(p)
    _same_poses(back.poses, t.poses, atol=1e-9)
    np.testing.assert_array_equal(back.timestamps, np.arange(len(t)))  # line index without a times file
    assert list(back.indices) == list(range(len(t)))
    timed = tr.read_kitti(p, times=tmp_path / "times.txt")
    np.testing.assert_allclose(timed.timestamps, t.timestamps, atol=1e-6)
    # a KITTI file named .txt is recognised by its 12 columns
    (tmp_path / "05.txt").write_text(p.read_text())
    assert tr.detect_trajectory_format(tmp_path / "05.txt") == "kitti"


def test_kitti_known_matrix(tmp_path):
    p = _write(tmp_path / "k.kitti", "1 0 0 1.5 0 1 0 -2 0 0 1 0.25\n0 -1 0 0 1 0 0 0 0 0 1 0\n")
    t = tr.read_trajectory(p)
    np.testing.assert_allclose(t.poses, [[1.5, -2, 0.25, 0, 0, 0], [0, 0, 0, 0, 0, np.pi / 2]], atol=1e-12)


@pytest.mark.parametrize("text, pattern", [
    ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", r"k\.kitti:2: 11 columns, expected 12"),
    ("1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n", r"k\.kitti:2: rotation is not a proper rotation"),
    ("1 0 0 0 0 1 0 0 0 0 1 0\n-1 0 0 0 0 1 0 0 0 0 1 0\n", r"k\.kitti:2: .*det = -1"),
])
def test_kitti_malformed(tmp_path, text, pattern):
    with pytest.raises(FormatError, match=pattern):
        tr.read_trajectory(_write(tmp_path / "k.kitti", text))


def test_kitti_times_count_mismatch(tmp_path):
    p = _write(tmp_path / "k.kitti", "1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(FormatError, match=r"times\.txt: 2 timestamps for 1 poses"):
        tr.read_kitti(p, times=_write(tmp_path / "times.txt", "0.0\n0.1\n"))


# ---------------------------------------------------------------- CSV

def test_csv_one_based_index_to_zero_based(tmp_path):
    p = _write(tmp_path / "p.csv", "index,x,y,z,roll,pitch,yaw\n1,0,0,0,0,0,0\n2,1.5,2,0,0,0,0.5\n5,3,4,0.1,0.01,0.02,-3\n")
    t = tr.read_trajectory(p)
    assert list(t.indices) == [0, 1, 4]
    np.testing.assert_array_equal(t.timestamps, [0, 1, 4])  # no timestamp column: the index
    np.testing.assert_allclose(t.poses[2], [3, 4, 0.1, 0.01, 0.02, -3])


def test_csv_timestamp_column_degrees_and_any_order(tmp_path):
    p = _write(tmp_path / "p.csv", "timestamp, yaw_deg, x, y, z, roll, pitch\n10.5,90,1,2,3,0,0\n")
    t = tr.read_trajectory(p)
    assert t.indices is None and t.timestamps[0] == 10.5
    np.testing.assert_allclose(t.poses[0], [1, 2, 3, 0, 0, np.pi / 2])


def test_csv_quoted_header_spaces_and_crlf(tmp_path):
    p = tmp_path / "q.csv"
    p.write_bytes(b'"index", "x","y","z","roll","pitch","yaw"\r\n1, 0.5,0,0,0,0,0\r\n2 ,1,0,0,0,0,0.25\r\n')
    t = tr.read_trajectory(p)
    np.testing.assert_allclose(t.poses[:, [0, 5]], [[0.5, 0], [1, 0.25]])


def test_single_frames_file(tmp_path):
    p = _write(tmp_path / "scan010.frames", "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1\n1 0 0 0 0 1 0 0 0 0 1 0 0 0 100 1 1\n")
    t = tr.read_trajectory(p, history=True)
    assert list(t.indices) == [10] and len(t.meta["history"][0]) == 2
    np.testing.assert_allclose(t.poses[0], [1, 0, 0, 0, 0, 0], atol=1e-12)  # z_uos 100 cm = our x 1 m


def test_csv_round_trip(tmp_path):
    for t in (_random_traj(), _random_traj(indices=False)):
        back = tr.read_trajectory(tr.write_trajectory(t, tmp_path / "o.csv"))
        np.testing.assert_allclose(back.poses, t.poses, atol=1e-9)
        np.testing.assert_allclose(back.timestamps, t.timestamps, atol=1e-6)
        assert (back.indices is None) == (t.indices is None)
        if t.indices is not None:
            np.testing.assert_array_equal(back.indices, t.indices)
    first = (tmp_path / "o.csv").read_text().splitlines()[0]
    assert first == "timestamp,x,y,z,roll,pitch,yaw"


@pytest.mark.parametrize("text, pattern", [
    ("index,x,y,z,roll,pitch\n1,0,0,0,0,0\n", r"p\.csv:1: header lacks column\(s\) yaw"),
    ("index,x,y,z,roll,pitch,yaw\n1,0,0,0,0,0,0\n2,0,0,0,0,0\n", r"p\.csv:3: 6 columns, expected 7"),
    ("index,x,y,z,roll,pitch,yaw\n1,0,0,0,0,0,0\n2,0,,0,0,0,0\n", r"p\.csv:3: column 3: '' is not a number"),
    ("index,x,y,z,roll,pitch,yaw\n1,0,0,0,0,0,0\n0,0,0,0,0,0,0\n", r"p\.csv:3 \(index\): index 0.0 is not a scan number"),
    ("index,x,y,z,roll,pitch,yaw\n1,0,0,0,inf,0,0\n", r"p\.csv:2: column 5: non-finite"),
    ("index,x,y,z,roll,pitch,yaw\n", r"p\.csv: no pose lines"),
    ("", r"p\.csv: empty file"),
])
def test_csv_malformed(tmp_path, text, pattern):
    with pytest.raises(FormatError, match=pattern):
        tr.read_trajectory(_write(tmp_path / "p.csv", text))


# ---------------------------------------------------------------- 3DTK folders

def test_frames_file_by_hand(tmp_path):
    # identity rotation, translation (100, 200, 300) cm in uos, type ICP; last line is final
    ident = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 0\n"
    moved = "1 0 0 0 0 1 0 0 0 0 1 0 100 200 300 1 3\n"
    _write(tmp_path / "scan000.frames", ident + moved)
    _write(tmp_path / "scan001.frames", ident)
    t = tr.read_trajectory(tmp_path, history=True)
    assert tr.detect_trajectory_format(tmp_path) == "frames"
    assert list(t.indices) == [0, 1]
    np.testing.assert_allclose(t.poses[0], [3, -1, 2, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(t.poses[1], np.zeros(6), atol=1e-12)
    assert len(t.meta["history"][0]) == 2 and list(t.meta["history_types"][0]) == [0, 3]
    assert list(t.meta["final_types"]) == [3, 0]


def test_frames_column_major_rotation(tmp_path):
    """A frames line is EulerToMatrix4's array: its rotation must equal the same pose
    read from a .pose file."""
    rpos, theta = np.array([120.0, -30.0, 450.0]), np.radians([5.0, 40.0, -12.0])
    vals = uos_frame.matrix_to_opengl(uos_frame.uos_pose_to_matrix(rpos, theta))
    np.testing.assert_allclose(vals[8:11], [np.sin(theta[1]), -np.sin(theta[0]) * np.cos(theta[1]),
                                            np.cos(theta[0]) * np.cos(theta[1])])  # alignxf[8..10]
    (tmp_path / "f").mkdir()
    _write(tmp_path / "f" / "scan004.frames", " ".join(f"{v:.12g}" for v in vals) + " 1\n")
    deg = np.degrees(theta)
    _write(tmp_path / "scan004.pose", f"{rpos[0]} {rpos[1]} {rpos[2]}\n{deg[0]:.12g} {deg[1]:.12g} {deg[2]:.12g}\n")
    a = tr.read_trajectory(tmp_path / "f")
    b = tr.read_trajectory(tmp_path / "scan004.pose")
    assert list(a.indices) == list(b.indices) == [4]
    _same_poses(a.poses, b.poses, atol=1e-9)


def test_frames_and_pose_folder_round_trips(tmp_path):
    t = _random_traj()
    tr.write_trajectory(t, tmp_path / "frames_out")
    tr.write_trajectory(t, tmp_path / "pose_out", "pose")
    assert min(p.name for p in (tmp_path / "frames_out").iterdir()) == "scan003.frames"
    for folder, fmt in (("frames_out", "frames"), ("pose_out", "pose")):
        back = tr.read_trajectory(tmp_path / folder)
        assert back.meta["source_format"] == fmt
        np.testing.assert_array_equal(back.indices, t.indices)
        _same_poses(back.poses, t.poses, atol=1e-6)
    # history is written back as read
    h = tr.read_trajectory(tmp_path / "frames_out", history=True)
    h.meta["history"][0] = np.vstack([np.zeros(6), h.meta["history"][0]])
    h.meta["history_types"][0] = np.array([0, 4])
    tr.write_trajectory(h, tmp_path / "frames_out")  # existing folder: files replaced one by one
    h2 = tr.read_frames_folder(tmp_path / "frames_out", history=True)
    assert len(h2.meta["history"][0]) == 2 and list(h2.meta["history_types"][0]) == [0, 4]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("text, pattern", [
    ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1\n1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n", r"scan002\.frames:2: 16 columns, expected 17"),
    ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1\n1 0 0 0 0 1 0 0 0 0 1 0 0 0 a 1 1\n", r"scan002\.frames:2: column 15: 'a'"),
    ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1\n2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1\n", r"scan002\.frames:2: rotation is not a proper"),
    ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1\n1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 2 1\n", r"scan002\.frames:2: matrix is not homogeneous"),
    ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1\n1 0 0 0 0 1 0 0 0 0 1 0 0 0\n", r"scan002\.frames:2: 14 columns.*truncated"),
    ("", r"scan002\.frames: empty file"),
])
def test_frames_malformed(tmp_path, text, pattern):
    _write(tmp_path / "scan002.frames", text)
    with pytest.raises(FormatError, match=pattern):
        tr.read_trajectory(tmp_path)


def test_pose_folder_malformed_and_empty_folder(tmp_path):
    _write(tmp_path / "scan000.pose", "0 0 0\n0 0 0\n")
    _write(tmp_path / "scan001.pose", "0 0 0\n0 0 x\n")
    with pytest.raises(FormatError, match=r"scan001\.pose:2: column 3: 'x'"):
        tr.read_trajectory(tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match="unknown trajectory format"):
        tr.read_trajectory(tmp_path / "empty")
    with pytest.raises(FormatError, match=r"empty: no scanNNN\.frames files"):
        tr.read_trajectory(tmp_path / "empty", "frames")


# ---------------------------------------------------------------- rts, detection, writing rules

def test_rts_odometry_through_read_trajectory(tmp_path):
    p = _write(tmp_path / pc.RTS_ODOMETRY_NAME, "0 1000 0 0 0 0 0\n0.1 2000 0 0 0 0 0\n")
    assert tr.detect_trajectory_format(p) == "rts"
    t = tr.read_trajectory(p)
    np.testing.assert_allclose(t.xyz, [[1, 0, 0], [2, 0, 0]])  # z_uos is our x


def test_detect_trajectory_format(tmp_path):
    assert tr.detect_trajectory_format(tmp_path / "a.tum") == "tum"
    assert tr.detect_trajectory_format(tmp_path / "a.kitti") == "kitti"
    assert tr.detect_trajectory_format(tmp_path / "a.csv") == "csv"
    assert tr.detect_trajectory_format(_write(tmp_path / "x.dat", "index,x,y,z,roll,pitch,yaw\n")) == "csv"
    assert tr.detect_trajectory_format(_write(tmp_path / "y.txt", "# t\n1 2 3 4 5 6 7 8\n")) == "tum"
    assert tr.detect_trajectory_format(_write(tmp_path / "z.txt", "1 2 3\n")) is None
    assert tr.detect_trajectory_format(tmp_path) is None


def test_write_trajectory_rules(tmp_path):
    t = _random_traj(5)
    with pytest.raises(ValueError, match="cannot tell the trajectory format"):
        tr.write_trajectory(t, tmp_path / "a.xyz")
    bad = Trajectory(t.timestamps, np.where(np.arange(6) == 2, np.nan, t.poses), t.indices)
    with pytest.raises(ValueError, match="non-finite"):
        tr.write_trajectory(bad, tmp_path / "b.txt")
    dup = Trajectory(t.timestamps, t.poses, np.zeros(5, dtype=int))
    with pytest.raises(ValueError, match="unique"):
        tr.write_trajectory(dup, tmp_path / "folder")
    assert list(tmp_path.iterdir()) == []


def test_describe_trajectory_frames_folder(tmp_path):
    t = Trajectory(np.arange(3.0), [[0, 0, 0, 0, 0, 0], [3, 4, 0, 0, 0, 0], [3, 4, 1, 0, 0, 0]], np.arange(3))
    tr.write_trajectory(t, tmp_path / "run")
    d = tr.describe_trajectory(tmp_path / "run")
    assert d["format"] == "frames" and d["n_poses"] == 3 and d["has_indices"]
    assert d["length"] == pytest.approx(6.0, abs=1e-6)
    assert d["extent"]["max"] == pytest.approx([3, 4, 1], abs=1e-6)
    assert d["timestamps_from"] == "index"
