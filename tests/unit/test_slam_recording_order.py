"""SLAM over a dataset runs a log in recording order from each scan's own odometry pose.

A CARMEN log can stamp a record earlier than the one before it (Intel: 631 records); the
store keeps scans in stamp order, `scan_odometry` keeps the recording order.
"""

import numpy as np
import pytest
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)
from test_slam_2d import _poses6, _scans

from backend.algorithms import slam
from backend.algorithms.trajectory import Trajectory
from backend.dataset import Dataset, Manifest, Scans
from backend.pipelines.slam import run_slam_on_dataset, start_poses


def _late_log():
    """12 scans along a street, recorded in order; record 5 stamped before records 3 and 4."""
    truth = S.loop_path(step=1.5)[:12]
    t_rec = np.arange(12) * 0.2
    t_rec[5] = t_rec[3] - 0.05
    by_stamp = np.argsort(t_rec, kind="stable")  # dataset scan d = record by_stamp[d]
    scans = _scans(truth)
    rec_of = np.empty(12, np.int64)
    rec_of[by_stamp] = np.arange(12)  # record r is dataset scan rec_of[r]
    odo6 = _poses6(truth)
    ds = Dataset(
        Manifest(name="late", n_scans=12, crs="local", offset=(0.0, 0.0), scan_kind="2d",
                 sensors=["scans", "odometry", "scan_odometry"]),
        t_rec[by_stamp], scans=Scans.from_list([scans[r] for r in by_stamp]),
        # the ODOM stream at the records' true times: at record 5's late stamp it is elsewhere
        odometry=Trajectory(np.arange(12) * 0.2, odo6),
        scan_odometry=Trajectory(t_rec, odo6, indices=rec_of))
    ds.validate()
    return ds, truth, scans, rec_of


def test_scans_run_in_recording_order_from_their_own_pose():
    ds, truth, scans, rec_of = _late_log()
    order, init = start_poses(ds, "auto", 12)
    assert order.tolist() == rec_of.tolist()
    np.testing.assert_array_equal(init, _poses6(truth))
    tr, res = run_slam_on_dataset(ds, "pairwise-icp")
    # the same computation as the strategy over the records as taken, renamed to stamp order
    as_stored = [s.astype(np.float32) for s in scans]
    direct = slam.run_strategy(as_stored, _poses6(truth), "pairwise-icp", slam.SlamConfig.for_scan_kind("2d"),
                               timestamps=ds.scan_odometry.timestamps)
    np.testing.assert_allclose(tr.poses[rec_of], direct.poses, atol=1e-12)
    assert tr.indices.tolist() == list(range(12)) and np.all(np.diff(tr.timestamps) >= 0)
    assert np.abs(tr.poses[rec_of][:, :2] - truth[:, :2]).max() < 0.05
    # graph edges join scans that follow each other in the recording, named as dataset scans
    rec_pos = np.argsort(rec_of)
    assert all(rec_pos[b] == rec_pos[a] + 1 for a, b in res.edges)
    assert set(res.history_scan.tolist()) == set(range(12))
    np.testing.assert_array_equal(res.icp_stats["pairs"][rec_of], direct.icp_stats["pairs"])
    # deskew would need the stamps to time the scans: the one that goes back is reported
    assert any("go back" in n for n in slam.run_strategy(
        scans, _poses6(truth), "pairwise-icp", slam.SlamConfig.for_scan_kind("2d", deskew_sweep=0.0067),
        timestamps=ds.scan_odometry.timestamps).notes)


def test_the_odometry_stream_can_still_be_chosen():
    ds, truth, _, _ = _late_log()
    order, init = start_poses(ds, "wheel", 12)
    assert order.tolist() == list(range(12))  # stamp order, the stream at the stamps
    np.testing.assert_allclose(init[:, 0], np.interp(ds.scan_timestamps, np.arange(12) * 0.2, truth[:, 0]))


def test_scan_odometry_asked_for_but_absent_is_a_clear_error():
    ds, *_ = _late_log()
    ds.scan_odometry = None
    with pytest.raises(ValueError, match="no scan_odometry"):
        start_poses(ds, "scan", 12)


def test_first_n_scans_are_the_first_n_recorded():
    ds, *_ = _late_log()
    tr, res = run_slam_on_dataset(ds, "pairwise-icp", n_scans=6)
    # records 0..5 are dataset scans 0, 1, 2, 4, 5 and 3 (record 5 is stamped before 3 and 4)
    assert tr.indices.tolist() == [0, 1, 2, 3, 4, 5]
    assert sorted(set(res.edges.ravel().tolist())) == [0, 1, 2, 3, 4, 5]
    assert np.all(np.diff(tr.timestamps) >= 0)
