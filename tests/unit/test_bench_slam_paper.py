"""bench_slam_paper's last-loop bookkeeping on a tiny synthetic route."""

import numpy as np

from bench.bench_slam_paper import false_loop_edges, last_loop, loop_found, pass_geometry, poses_at_registration


def _route():
    # Out along y = 0 (scans 0-9), a detour far away (10-29), back along y = 1 at z = 3 (30-39).
    out = np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)]
    away = np.c_[np.full(20, 50.0), np.arange(20.0) * 5, np.zeros(20)]
    back = np.c_[np.arange(10.0)[::-1], np.ones(10), np.full(10, 3.0)]
    return np.vstack([out, away, back])


def test_last_loop_is_the_latest_run_of_scans_meeting_older_ones():
    new, old = last_loop(_route(), dist=2.0, min_gap=5)
    assert list(new) == list(range(30, 40))
    assert list(old) == list(range(9, -1, -1))  # the nearest outbound scan of each
    assert last_loop(_route()[:30], dist=2.0, min_gap=5) is None


def test_loop_found_counts_only_edges_between_the_two_passes():
    new, old = last_loop(_route(), dist=2.0, min_gap=5)
    seq = np.c_[np.arange(39), np.arange(1, 40)]
    assert loop_found(seq, new, old, margin=2) == 0
    assert loop_found(np.vstack([seq, [[3, 35], [36, 4], [20, 38]]]), new, old, margin=2) == 2


def test_poses_at_registration_ignore_the_relaxation_that_followed():
    T = _route()
    new, old = last_loop(T, dist=2.0, min_gap=5)
    poses = np.c_[T, np.zeros((len(T), 3))]
    lifted = poses.copy()
    lifted[:, 2] += 10.0  # what a relaxation at scan 30 wrote for every scan
    n = len(T)
    hist = {"history_scan": np.r_[np.arange(n), np.arange(n)],
            "history_step": np.r_[np.arange(n), np.full(n, 30)],
            "history_poses": np.vstack([poses, lifted])}
    hist["history_step"][30] = 30  # scan 30's ICP entry comes before the relaxation at its step
    a, b = poses_at_registration(lifted, hist, new, old)
    assert np.allclose(a[0], poses[30]) and np.allclose(b[0], poses[9])
    assert np.allclose(b[1:], lifted[old[1:]])  # later scans saw the relaxed older poses
    g = pass_geometry(T, *poses_at_registration(lifted, None, new, old), new, old)
    assert abs(g["dz_err_max"]) < 1e-12 and abs(g["min_d2"] - 1.0) < 1e-12


def test_edges_far_apart_in_the_truth_do_not_close_the_loop_and_count_as_false():
    T = _route()
    new, old = last_loop(T, dist=2.0, min_gap=5)
    edges = np.array([[0, 1], [3, 35], [0, 31]])  # 3-35: 1.4 m apart in the truth; 0-31: 8.1 m
    assert loop_found(edges, new, old, margin=2, truth_xy=T[:, :2], near=4.0) == 1
    assert loop_found(edges, new, old, margin=2) == 2
    assert false_loop_edges(edges, T[:, :2], min_gap=5, far=4.0) == (2, 1)
