"""CARMEN logs and relations files on small hand-made logs."""

from __future__ import annotations

import bz2
import gzip
import math

import numpy as np
import pytest

from backend.errors import FormatError
from backend.formats.carmen import carmen_to_dataset, read_carmen, read_relations


def _flaser(ranges, pose=(1.0, 2.0, 0.5), odom=(1.0, 2.0, 0.5), t=10.0, kind="FLASER"):
    r = " ".join(f"{v:.2f}" for v in ranges)
    return f"{kind} {len(ranges)} {r} {pose[0]} {pose[1]} {pose[2]} {odom[0]} {odom[1]} {odom[2]} {t:.6f} host {t:.6f}\n"


def _odom(x, y, th, t):
    return f"ODOM {x} {y} {th} 0.1 0.0 0.0 {t:.6f} host {t:.6f}\n"


def _robotlaser(ranges, t=20.0, start=-1.0, res=0.5, maxr=30.0, laser=(3.0, 4.0, 0.0), robot=(3.0, 4.0, 0.0)):
    r = " ".join(f"{v:.2f}" for v in ranges)
    return (f"ROBOTLASER1 0 {start} 3.14159 {res} {maxr} 0.01 0 {len(ranges)} {r} 2 100 200 "
            f"{laser[0]} {laser[1]} {laser[2]} {robot[0]} {robot[1]} {robot[2]} 0.0 0.0 0.5 0.5 0.0 "
            f"{t:.6f} host {t:.6f}\n")


LOG = ("# CARMEN Logfile\n# comment line\nPARAM robot_frontlaser_offset 0.0 nohost 0\n"
       + _odom(0, 0, 0, 1.0) + _flaser([1.0, 2.0, 3.0], t=1.05) + _odom(0.1, 0, 0.01, 1.1)
       + "SYNC tag 1.2 host 1.2\n" + _flaser([4.0, 90.0, 0.0], t=1.15, kind="RLASER")
       + _robotlaser([5.0, 6.0, 7.0], t=1.3) + "TRUEPOS 1 2 3 1 2 3 1.4 host 1.4\n")


@pytest.mark.parametrize("compress", [None, "gz", "bz2"])
def test_reads_all_record_kinds(tmp_path, compress):
    p = tmp_path / ("log.clf" + (f".{compress}" if compress else ""))
    data = LOG.encode()
    p.write_bytes(gzip.compress(data) if compress == "gz" else bz2.compress(data) if compress == "bz2" else data)
    log = read_carmen(p)
    assert log.n_odometry == 2 and log.n_laser == 3
    assert log.laser_kinds == ["FLASER", "RLASER", "ROBOTLASER1"]
    assert log.laser_timestamps.tolist() == [1.05, 1.15, 1.3]  # ipc_timestamp
    assert log.odom_timestamps.tolist() == [1.0, 1.1]
    assert np.allclose(log.odom_poses[1], [0.1, 0, 0.01])
    assert np.allclose(log.ranges[0], [1, 2, 3])
    # FLASER with an unusual beam count: 180 degrees from right to left, end to end
    assert log.angles[0][0] == pytest.approx(-math.pi / 2) and log.angles[0][-1] == pytest.approx(math.pi / 2)
    assert np.allclose(log.angles[2], [-1.0, -0.5, 0.0])  # ROBOTLASER1 start + i * res
    assert log.max_ranges[2] == 30.0 and np.isnan(log.max_ranges[0])
    assert np.allclose(log.laser_poses[0], [1, 2, 0.5])
    assert log.params == {"robot_frontlaser_offset": "0.0"}
    assert log.lines.tolist() == [5, 8, 9]


@pytest.mark.parametrize("n,last_deg", [(180, 89.0), (181, 90.0), (360, 89.5), (361, 90.0), (401, 10.0)])
def test_flaser_angles_follow_carmen(tmp_path, n, last_deg):
    p = tmp_path / "log.clf"
    p.write_text(_flaser([1.0] * n))
    a = read_carmen(p).angles[0]
    assert np.degrees(a[0]) == pytest.approx(-90.0) and np.degrees(a[-1]) == pytest.approx(last_deg, abs=1e-4)


def test_points_drop_invalid_and_move_to_robot_frame(tmp_path):
    p = tmp_path / "log.clf"
    # laser 0.5 m ahead of the robot (robot at yaw 0)
    p.write_text(_odom(0, 0, 0, 1.0) + _flaser([1.0, 85.0, 0.0], pose=(0.5, 0.0, 0.0), odom=(0.0, 0.0, 0.0), t=1.0))
    log = read_carmen(p)
    pts = log.points(0)
    assert pts.shape == (1, 3)  # 85 m >= 80 m max and 0 m are dropped
    assert np.allclose(pts[0], [0.5 + 0.0, -1.0, 0.0], atol=1e-6)  # first beam at -90 degrees
    assert log.points(0, max_range=100).shape == (2, 3)


def test_dataset_one_scan_per_laser_record(tmp_path):
    p = tmp_path / "log.clf"
    p.write_text(LOG)
    ds = carmen_to_dataset(read_carmen(p), "tiny")
    assert ds.manifest.n_scans == 3 and ds.manifest.scan_kind == "2d"
    assert ds.scan_timestamps.tolist() == [1.05, 1.15, 1.3]
    assert np.all(ds.scans.points[:, 2] == 0)
    assert len(ds.odometry) == 2 and ds.odometry.poses[1, 5] == pytest.approx(0.01)
    assert len(ds.scans[1]) == 1  # RLASER: 90 m and 0 m dropped
    front = carmen_to_dataset(read_carmen(p), "front", kinds=("FLASER",))
    assert front.manifest.n_scans == 1


@pytest.mark.parametrize("bad,needle", [
    (_odom(0, 0, 0, 2.0).replace(" 0.1 ", " "), "expected 10 fields"),
    (_odom(0, 0, 0, 2.0).replace(" 0.1 ", " fast "), "'fast'"),
    (_odom(0, 0, 0, 2.0).replace(" 0.1 ", " nan "), "non-finite"),
    (_flaser([1.0, 2.0])[:-20] + "\n", "truncated line"),
    (_flaser([1.0, 2.0]).replace("1.00", "inf"), "non-finite"),
    (_flaser([1.0, 2.0]).replace("FLASER 2", "FLASER two"), "not an integer"),
    (_robotlaser([1.0, 2.0]).replace(" 2 100 200 ", " 2 100 "), "ROBOTLASER1"),
])
def test_malformed_record_names_the_line(tmp_path, bad, needle):
    p = tmp_path / "bad.clf"
    p.write_text(_odom(0, 0, 0, 1.0) + "# ok\n" + bad + _odom(0, 0, 0, 3.0))
    with pytest.raises(FormatError) as e:
        read_carmen(p)
    assert e.value.line == 3 and f"{p}:3" in str(e.value) and needle in str(e.value)


def test_empty_log(tmp_path):
    p = tmp_path / "empty.clf"
    p.write_text("# only comments\nPARAM a b nohost 0\n")
    with pytest.raises(FormatError, match="no ODOM or laser records"):
        read_carmen(p)


def test_truncated_archive(tmp_path):
    data = bz2.compress((LOG * 200).encode())
    p = tmp_path / "cut.clf.bz2"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError) as e:
        read_carmen(p)
    assert "truncated" in str(e.value) and str(p) in str(e.value)


# ---------------------------------------------------------------- relations

def test_relations(tmp_path):
    p = tmp_path / "x.relations"
    p.write_text("# timestamp1 timestamp2 x y z roll pitch yaw\n"
                 "1.0 2.0 0.5 0.1 0 0 0 0.2\n\n3.0 4.0 -0.5 0 0 0 -0 -0.1\n")
    r = read_relations(p)
    assert len(r) == 2 and r.t1.tolist() == [1.0, 3.0] and r.t2.tolist() == [2.0, 4.0]
    assert np.allclose(r.rel[0], [0.5, 0.1, 0, 0, 0, 0.2])


@pytest.mark.parametrize("bad,needle", [("1 2 3 4 5 6 7\n", "found 7"), ("1 2 3 4 5 6 7 x\n", "'x'"),
                                        ("1 2 3 4 5 6 7 nan\n", "non-finite")])
def test_relations_bad_line(tmp_path, bad, needle):
    p = tmp_path / "x.relations"
    p.write_text("1 2 0 0 0 0 0 0\n" + bad)
    with pytest.raises(FormatError) as e:
        read_relations(p)
    assert e.value.line == 2 and needle in str(e.value)


def test_relations_empty(tmp_path):
    p = tmp_path / "x.relations"
    p.write_text("# nothing\n")
    with pytest.raises(FormatError, match="empty"):
        read_relations(p)


def test_records_stamped_before_their_predecessor_are_counted_with_their_line(tmp_path):
    p = tmp_path / "log.clf"
    # the second FLASER (line 3) is stamped before the first: it is stored first, and reported
    p.write_text(_odom(0, 0, 0, 1.0) + _flaser([1.0], t=1.2) + _flaser([2.0], t=1.1) + _flaser([3.0], t=1.3))
    ds = carmen_to_dataset(read_carmen(p), "late")
    assert ds.scan_timestamps.tolist() == [1.1, 1.2, 1.3]
    assert ds.manifest.provenance["out_of_order_records"] == {"count": 1, "first_line": 3}
    p.write_text(_odom(0, 0, 0, 1.0) + _flaser([1.0], t=1.1) + _flaser([2.0], t=1.2))
    assert "out_of_order_records" not in carmen_to_dataset(read_carmen(p), "ok").manifest.provenance


def test_scan_odometry_keeps_each_records_own_pose_in_file_order(tmp_path):
    p = tmp_path / "log.clf"
    # file order: records at 1.2, 1.1 (late), 1.3 with their own robot poses; stored by stamp
    poses = [(1.0, 0.0, 0.1), (2.0, 0.5, 0.2), (3.0, 1.0, 0.3)]  # laser = robot pose: points at their range
    p.write_text(_odom(0, 0, 0, 1.0) + _flaser([1.0], pose=poses[0], odom=poses[0], t=1.2)
                 + _flaser([2.0], pose=poses[1], odom=poses[1], t=1.1)
                 + _flaser([3.0], pose=poses[2], odom=poses[2], t=1.3))
    ds = carmen_to_dataset(read_carmen(p), "late")
    rec = ds.scan_odometry
    assert "scan_odometry" in ds.manifest.sensors
    assert rec.indices.tolist() == [1, 0, 2]  # the first record is the second scan by stamp
    assert rec.timestamps.tolist() == [1.2, 1.1, 1.3]
    np.testing.assert_allclose(rec.poses[:, [0, 1, 5]], poses)
    np.testing.assert_allclose(rec.poses[:, 2:5], 0.0)
    # each pose belongs to its scan: scan 0 by stamp (t=1.1) is the record with 2.0 m readings
    assert ds.scan_timestamps[rec.indices].tolist() == rec.timestamps.tolist()
    assert np.linalg.norm(ds.scans[int(rec.indices[1])][0]) == pytest.approx(2.0)
