"""Hand-computed cases for every alignment, association, angle wrapping and score; properties."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.algorithms import geometry as g
from backend.algorithms import metrics as m
from backend.algorithms.trajectory import Trajectory


def traj(poses, t=None, indices=None):
    poses = np.asarray(poses, float)
    if poses.shape[1] == 3:  # x, y, yaw
        p = np.zeros((len(poses), 6))
        p[:, :2], p[:, 5] = poses[:, :2], poses[:, 2]
        poses = p
    t = np.arange(len(poses), dtype=float) if t is None else t
    return Trajectory(t, poses, indices=indices)


def random_traj(rng, n=50, planar=False):
    p = np.zeros((n, 6))
    p[:, :3] = np.cumsum(rng.normal(0, 1, (n, 3)), axis=0)
    p[:, 5] = np.cumsum(rng.normal(0, 0.2, n))
    if planar:
        p[:, 2] = 0
    else:
        p[:, 3:5] = rng.normal(0, 0.1, (n, 2))
    p[:, 5] = g.wrap_angle(p[:, 5])
    return Trajectory(np.arange(n) * 0.1, p)


# ----------------------------------------------------------------- statistics and angles

def test_summary_hand_computed():
    s = m.summary([3.0, 4.0, 0.0, 1.0])
    assert s["n"] == 4 and s["max"] == 4.0 and s["min"] == 0.0
    assert s["mean"] == 2.0 and s["median"] == 2.0
    assert s["rmse"] == pytest.approx(math.sqrt(26 / 4))
    assert s["sse"] == 26.0
    assert s["std"] == pytest.approx(math.sqrt((1 + 4 + 4 + 1) / 4))


def test_rotation_angles_exact_small_and_large():
    for a in (1e-9, 1e-5, 0.3, np.pi / 2, 3.0, np.pi):
        assert m.rotation_angles(g.rot_from_euler(0, 0, a)) == pytest.approx(a, rel=1e-9)
    R = g.rot_from_euler(0.2, -0.1, 0.05)
    axis_angle = np.linalg.norm(__import__("scipy.spatial.transform", fromlist=["Rotation"]).Rotation.from_matrix(R).as_rotvec())
    assert m.rotation_angles(R) == pytest.approx(axis_angle, rel=1e-12)


def test_yaw_wrapping():
    d = np.radians([350.0, -190.0, 10.0, 180.0, 540.0])
    wrapped = np.degrees(m.yaw_errors(d, 0.0))
    np.testing.assert_allclose(wrapped, [10.0, 170.0, 10.0, 180.0, 180.0], atol=1e-9)
    assert np.all((wrapped >= 0) & (wrapped <= 180))
    np.testing.assert_allclose(np.degrees(m.yaw_errors(d, 0.0, wrap=False)), [350, 190, 10, 180, 540], atol=1e-9)


# ----------------------------------------------------------------- association

def test_match_time_indices_hand():
    # binary-exact stamps, so that the ties are real ties
    s1 = np.array([0.0, 1.0, 2.125, 3.0, 10.0, -5.0])
    s2 = np.array([0.125, 0.75, 1.25, 2.0, 2.25, 3.5])
    i1, i2 = m.match_time_indices(s1, s2, max_diff=0.25)
    # 1.0 is equally close to 0.75 and 1.25, 2.125 to 2.0 and 2.25: the earlier wins; 3.0 is 0.5 away.
    assert i1.tolist() == [0, 1, 2] and i2.tolist() == [0, 1, 3]


def test_match_time_indices_equals_evo_on_random_stamps():
    sync = pytest.importorskip("evo.core.sync")
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = np.sort(rng.uniform(0, 10, 200))
        b = np.sort(rng.uniform(0, 10, 300))
        b[::7] = np.round(b[::7], 1)
        for md in (0.005, 0.02, 0.1):
            i1, i2 = m.match_time_indices(a, b, md)
            e1, e2 = sync.matching_time_indices(a, b, md)
            assert i1.tolist() == e1 and i2.tolist() == e2
        # unsorted second list: evo's linear fallback
        c = rng.permutation(b)
        i1, i2 = m.match_time_indices(a, c, 0.02)
        e1, e2 = sync.matching_time_indices(a, c, 0.02)
        assert i1.tolist() == e1 and i2.tolist() == e2


def test_associate_shorter_drives_and_unique():
    ref = traj(np.zeros((5, 3)), t=np.array([0.0, 1.0, 2.0, 3.0, 4.0]))
    est = traj(np.zeros((2, 3)), t=np.array([1.004, 1.006]))
    r, e = m.associate(ref, est, max_diff=0.01)
    assert r.timestamps.tolist() == [1.0, 1.0] and len(e) == 2  # evo may reuse a pose
    r, e = m.associate(ref, est, max_diff=0.01, unique=True)
    assert r.timestamps.tolist() == [1.0] and e.timestamps.tolist() == [1.004]
    with pytest.raises(ValueError, match="no matching timestamps"):
        m.associate(ref, traj(np.zeros((1, 3)), t=np.array([9.0])))


def test_associate_by_index():
    ref = traj(np.arange(15).reshape(5, 3), indices=[0, 1, 2, 3, 4])
    est = traj(np.arange(9).reshape(3, 3), indices=[4, 1, 7])
    r, e = m.associate(ref, est, by="index")
    assert r.indices.tolist() == [1, 4] and e.indices.tolist() == [1, 4]


# ----------------------------------------------------------------- alignment

def test_umeyama_rotation_translation_scale_hand():
    x = np.array([[0.0, 1, 0, 0], [0.0, 0, 1, 0], [0.0, 0, 0, 1]])  # origin + unit axes
    R = g.rot_z(np.pi / 2)
    y = 2.0 * R @ x + np.array([[1.0], [2.0], [3.0]])
    r, t, c = m.umeyama(x, y, with_scale=True)
    np.testing.assert_allclose(r, R, atol=1e-12)
    np.testing.assert_allclose(t, [1, 2, 3], atol=1e-12)
    assert c == pytest.approx(2.0)
    r, t, c = m.umeyama(x, y, with_scale=False)
    assert c == 1.0
    np.testing.assert_allclose(r, R, atol=1e-12)


def test_umeyama_never_reflects_and_rejects_degenerate():
    x = np.array([[0.0, 1, 0, 0], [0.0, 0, 1, 0], [0.0, 0, 0, 1]])
    y = x.copy()
    y[2] *= -1  # a mirror image: the best proper rotation, not the reflection
    r, _, _ = m.umeyama(x, y)
    assert np.linalg.det(r) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="degenerate"):
        m.umeyama(np.zeros((3, 4)), np.zeros((3, 4)))


def test_align_start_hand():
    # estimate starts at (1, 0) heading 90 deg and drives 1 m forward; the reference starts at 0 heading 0.
    ref = traj([[0, 0, 0], [5, 5, 0]])
    est = traj([[1, 0, np.pi / 2], [1, 1, np.pi / 2]])
    a = m.align(ref, est, "start")
    np.testing.assert_allclose(a.poses[0], ref.poses[0], atol=1e-12)
    np.testing.assert_allclose(a.poses[1], [1, 0, 0, 0, 0, 0], atol=1e-12)


def test_align_start_full_6d():
    ref = Trajectory([0, 1], [[1, 2, 3, 0.1, 0.2, 0.3], [0, 0, 0, 0, 0, 0]])
    est = Trajectory([0, 1], [[-4, 0, 1, -0.3, 0.1, 2.0], [0, 0, 0, 0, 0, 0]])
    a = m.align(ref, est, "start")
    np.testing.assert_allclose(a.matrices()[0], ref.matrices()[0], atol=1e-12)
    # the relative motion is preserved
    np.testing.assert_allclose(g.relative(a.matrices()[0], a.matrices()[1]),
                               g.relative(est.matrices()[0], est.matrices()[1]), atol=1e-12)


def test_align_se2_rotates_about_z_only():
    ref = traj([[0, 0, 0], [1, 0, 0], [1, 1, np.pi / 2]])
    # the same path rotated by -90 deg about z, shifted by (3, 4), with z = 7
    est_p = np.zeros((3, 6))
    est_p[:, 0], est_p[:, 1] = [3, 3, 4], [4, 3, 3]
    est_p[:, 2] = 7.0
    est_p[:, 5] = [-np.pi / 2, -np.pi / 2, 0]
    a = m.align(ref, Trajectory(ref.timestamps, est_p), "se2")
    np.testing.assert_allclose(a.poses[:, :2], ref.poses[:, :2], atol=1e-12)
    np.testing.assert_allclose(g.wrap_angle(a.poses[:, 5] - ref.poses[:, 5]), 0, atol=1e-12)
    np.testing.assert_allclose(a.poses[:, 2], 7.0)  # z is not touched by a planar alignment


def test_align_se3_and_sim3_recover_transform():
    rng = np.random.default_rng(1)
    ref = random_traj(rng)
    G = g.pose_to_matrix([4, -2, 1, 0.3, -0.2, 1.1])
    est = m.apply_sim3(ref, G[:3, :3], G[:3, 3], 0.5)
    a = m.align(ref, est, "sim3")
    np.testing.assert_allclose(a.xyz, ref.xyz, atol=1e-9)
    np.testing.assert_allclose(a.matrices()[:, :3, :3], ref.matrices()[:, :3, :3], atol=1e-9)
    assert a.meta["alignment"]["scale"] == pytest.approx(2.0)
    b = m.align(ref, m.apply_sim3(ref, G[:3, :3], G[:3, 3]), "se3")
    np.testing.assert_allclose(b.xyz, ref.xyz, atol=1e-9)
    c = m.align(ref, est, "none")
    np.testing.assert_allclose(c.poses, est.poses)
    with pytest.raises(ValueError, match="alignment"):
        m.align(ref, est, "affine")


# ----------------------------------------------------------------- the paper's metric

def test_paper_scores_hand():
    ref = traj([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]], indices=np.arange(5))
    est = traj([[0, 0, 0], [1, 3, np.radians(10)], [2, 4, np.radians(350)], [3, 0, np.radians(200)]],
               indices=[0, 1, 2, 3])
    valid = np.array([True, True, False, True, True])
    origin = m.StartPose((0.0, 0.0, 0.0))  # the estimate starts at the known start pose
    s = m.paper_scores(ref, est, valid_mask=valid, start=origin)
    assert s["alignment"]["method"] == "start-pose"
    np.testing.assert_allclose(s["e_pos"], [0, 3, 4, 0], atol=1e-12)
    np.testing.assert_allclose(np.degrees(s["e_yaw"]), [0, 10, 10, 160], atol=1e-9)
    # valid and estimated: scans 0, 1, 3 (scan 2 invalid, scan 4 not estimated)
    assert s["n"] == 3 and s["n_valid"] == 4 and s["coverage"] == pytest.approx(0.75)
    assert s["rms_pos"] == pytest.approx(math.sqrt(9 / 3)) and s["max_pos"] == pytest.approx(3)
    assert s["rms_yaw_deg"] == pytest.approx(math.sqrt((100 + 160 ** 2) / 3))
    assert s["max_yaw_deg"] == pytest.approx(160)
    # unwrapped: the yaw difference is followed continuously along the scans, as the paper's
    # odometry drifted past 180 degrees
    est_u = traj([[0, 0, 0], [1, 0, np.radians(100)], [2, 0, np.radians(200)], [3, 0, np.radians(300)]],
                 indices=[0, 1, 2, 3])
    u = m.paper_scores(ref, est_u, wrap_yaw=False, start=origin)
    np.testing.assert_allclose(np.degrees(u["e_yaw"]), [0, 100, 200, 300], atol=1e-9)
    w = m.paper_scores(ref, est_u, start=origin)
    np.testing.assert_allclose(np.degrees(w["e_yaw"]), [0, 100, 160, 60], atol=1e-9)


def test_paper_scores_moves_by_start_pose():
    ref = traj([[10, 20, np.pi / 2], [10, 21, np.pi / 2]])
    est = traj([[0, 0, 0], [1, 0, 0]])  # SLAM in its own frame
    s = m.paper_scores(ref, est, start=m.StartPose((10.0, 20.0, np.pi / 2)))
    np.testing.assert_allclose(s["e_pos"], 0, atol=1e-12)
    assert s["rms_yaw_deg"] == pytest.approx(0, abs=1e-9)
    assert s["alignment"]["method"] == "start-pose"


def _drive(n=60, seed=3):
    """A curving path (truth) and a SLAM estimate of it in its own frame with a slow drift."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(np.r_[0.3, rng.normal(0, 0.05, n - 1)])
    xy = np.cumsum(np.c_[np.cos(yaw), np.sin(yaw)], 0) + [5.0, -2.0]
    truth = traj(np.c_[xy, yaw], indices=np.arange(n))
    drift = np.linspace(0, np.radians(2), n)
    e_yaw = yaw - yaw[0] + drift
    e_xy = np.cumsum(np.c_[np.cos(e_yaw), np.sin(e_yaw)], 0)
    e_xy -= e_xy[0]
    est = traj(np.c_[e_xy, e_yaw], indices=np.arange(n))
    return truth, est, m.StartPose(tuple(truth.poses[0]), 0, float(truth.timestamps[0]), "simulation start pose")


def test_paper_scores_do_not_move_with_the_references_first_pose():
    """The filter's estimate at scan 1 may be off before it converged; the scores must not follow it."""
    truth, est, start = _drive()
    base = m.paper_scores(truth, est, start=start)
    off = truth.poses.copy()
    off[0] += [0.12, -0.08, 0, 0, 0, np.radians(0.154)]  # issue 27's MCL at scan 1
    moved = m.paper_scores(traj(off[:, [0, 1, 5]], indices=np.arange(len(off))), est, start=start)
    np.testing.assert_allclose(moved["e_pos"][1:], base["e_pos"][1:], atol=1e-12)
    assert moved["alignment"]["method"] == "start-pose"
    # the old rule, the reference's first estimate, rotated the whole path by that error
    old = m.paper_scores(traj(off[:, [0, 1, 5]], indices=np.arange(len(off))), est, align_method="start")
    assert np.max(np.abs(old["e_pos"] - base["e_pos"])[1:]) > 0.1


def test_scores_against_a_noisy_reference_stay_within_its_noise():
    truth, est, start = _drive()
    rng = np.random.default_rng(7)
    noise = 0.05
    ref = truth.poses.copy()
    ref[:, :2] += rng.normal(0, noise / np.sqrt(2), (len(ref), 2))  # 2D RMS ~ noise
    ref[:, 5] += rng.normal(0, np.radians(0.05), len(ref))
    noisy = traj(ref[:, [0, 1, 5]], indices=np.arange(len(ref)))
    ref_err = m.paper_scores(truth, noisy, align_method="none")["rms_pos"]
    a, b = m.paper_scores(truth, est, start=start), m.paper_scores(noisy, est, start=start)
    assert abs(b["rms_pos"] - a["rms_pos"]) <= ref_err
    assert abs(b["rms_yaw_deg"] - a["rms_yaw_deg"]) <= 0.1


def test_paper_alignment_without_a_start_pose_is_named():
    truth, est, _ = _drive()
    s = m.paper_scores(truth, est)
    assert s["alignment"]["method"] == f"se2-first-{m.N_FIRST_ALIGN}"
    mapped = traj(truth.poses[:, [0, 1, 5]], indices=np.arange(len(truth)))
    mapped.meta["frame"] = "map"
    assert m.paper_scores(truth, mapped)["alignment"]["method"] == "none"


def test_an_estimate_without_the_start_scan_is_fitted_and_says_so():
    truth, est, start = _drive()
    s = m.paper_scores(truth, est.subset(slice(5, None)), start=start)
    assert s["alignment"]["method"] == f"se2-first-{m.N_FIRST_ALIGN}"
    assert "no pose at the start pose's scan" in s["alignment"]["source"]
    with pytest.raises(ValueError, match="start pose"):
        m.StartPose((1.0, 2.0))


def test_planar_start_pose_keeps_the_estimates_height_and_tilt():
    est0 = np.array([1.0, 2.0, 0.7, 0.02, -0.03, 0.4])
    T = m.start_pose_transform(est0, m.StartPose((10.0, -5.0, 1.2)))
    moved = g.matrix_to_pose(T @ g.pose_to_matrix(est0))
    np.testing.assert_allclose(moved, [10.0, -5.0, 0.7, 0.02, -0.03, 1.2], atol=1e-12)


# ----------------------------------------------------------------- APE, RPE, KITTI

def test_ape_hand():
    ref = traj([[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    est = traj([[0, 0, 0], [1, 1, np.radians(30)], [2, 0, 0]])
    a = m.ape(ref, est, "none")
    np.testing.assert_allclose(a["translation"]["errors"], [0, 1, 0])
    np.testing.assert_allclose(a["rotation_deg"]["errors"], [0, 30, 0], atol=1e-9)
    assert a["translation"]["rmse"] == pytest.approx(math.sqrt(1 / 3))


def test_rpe_frames_hand():
    ref = traj([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    est = traj([[0, 0, 0], [1, 0, 0], [2.5, 0, 0], [3.5, 0, 0]])
    r = m.rpe(ref, est, delta=1)
    np.testing.assert_allclose(r["translation"]["errors"], [0, 0.5, 0])
    r2 = m.rpe(ref, est, delta=2)
    assert r2["pairs"].tolist() == [[0, 2]]
    np.testing.assert_allclose(r2["translation"]["errors"], [0.5])
    r3 = m.rpe(ref, est, delta=2, all_pairs=True)
    assert r3["pairs"].tolist() == [[0, 2], [1, 3]]


def test_rpe_pairs_by_path_hand():
    xyz = np.array([[0, 0, 0], [0.6, 0, 0], [1.2, 0, 0], [1.3, 0, 0], [2.4, 0, 0], [3.0, 0, 0]], float)
    i, j = m.rpe_pairs(xyz, 1.0, "m")
    assert list(zip(i.tolist(), j.tolist())) == [(0, 2), (2, 4)]


def test_kitti_segments_scaled_straight_line():
    n = 1201
    ref = Trajectory(np.arange(n), np.column_stack([np.arange(n, dtype=float), np.zeros((n, 5))]))
    est = Trajectory(np.arange(n), np.column_stack([1.01 * np.arange(n, dtype=float), np.zeros((n, 5))]))
    k = m.kitti_segments(ref, est)
    assert k["t_err_pct"] == pytest.approx(1.0 * (101 / 100), rel=1e-2)
    assert k["r_err_deg_per_m"] == pytest.approx(0.0, abs=1e-12)
    # from frame 0 the 100 m segment ends at frame 101 (first with distance > 100)
    assert k["per_length"][100.0]["n"] == len(range(0, n - 101, 10))
    assert set(k["per_length"]) == {100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0}


# ----------------------------------------------------------------- relations

def test_relation_errors_hand():
    t = np.array([0.0, 1.0, 2.0])
    tr = m.planar_trajectory(t, [[0, 0, 0], [1, 0, np.pi / 2], [1, 1, np.pi / 2]])
    # true motions: 0->1 is (1, 0, +90deg); claim (1, 0.5, 80deg): errors 0.5 m and 10 deg.
    rel = np.array([[1, 0.5, 0, 0, 0, np.radians(80)], [1, 0, 0, 0, 0, 0]])
    r = m.relation_errors(tr, ([0.0, 1.0], [1.0, 2.0], rel))
    np.testing.assert_allclose(r["trans_errors"], [0.5, 0], atol=1e-12)
    np.testing.assert_allclose(r["rot_errors_deg"], [10, 0], atol=1e-9)
    assert r["n"] == 2 and r["trans_mean"] == pytest.approx(0.25) and r["trans_std"] == pytest.approx(0.25)
    assert r["rot2_mean_deg2"] == pytest.approx(50)
    # interpolated at t = 0.5 halfway; outside the span -> skipped
    r = m.relation_errors(tr, ([0.0, 0.0], [0.5, 5.0], np.zeros((2, 6))))
    assert r["n"] == 1 and r["n_skipped"] == 1
    assert r["trans_mean"] == pytest.approx(0.5) and r["rot_mean_deg"] == pytest.approx(45)
    r = m.relation_errors(tr, ([0.0], [0.5], np.zeros((1, 6))), lookup="nearest", max_diff=0.1)
    assert r["n"] == 0


# ----------------------------------------------------------------- properties

poses_strategy = st.integers(min_value=0, max_value=10_000)
rigid = st.tuples(*[st.floats(-100, 100)] * 3, *[st.floats(-3.1, 3.1)] * 3)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=poses_strategy)
def test_self_score_is_zero(seed):
    rng = np.random.default_rng(seed)
    t = random_traj(rng)
    for method in ("start", "se3", "sim3", "none"):
        a = m.ape(t, t, method)
        assert a["translation"]["max"] < 1e-8 and a["rotation_deg"]["max"] < 1e-6
    p = m.paper_scores(t, t)
    assert p["max_pos"] < 1e-8 and p["max_yaw_deg"] < 1e-6 and p["coverage"] == 1.0
    r = m.rpe(t, t)
    assert r["translation"]["max"] < 1e-8 and r["rotation_deg"]["max"] < 1e-6
    k = m.kitti_segments(t, t, lengths=(5.0, 10.0), step=2, by="time")
    assert k["n_segments"] > 0 and k["t_err_pct"] < 1e-6 and k["r_err_deg_per_m"] < 1e-6
    rel = m.relation_errors(t, (t.timestamps[:-5], t.timestamps[5:],
                                g.matrix_to_pose(g.relative(t.matrices()[:-5], t.matrices()[5:]))))
    assert rel["trans_mean"] < 1e-8 and rel["rot_mean_deg"] < 1e-6


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=poses_strategy, G=rigid)
def test_rigid_motion_of_both_leaves_scores_unchanged(seed, G):
    rng = np.random.default_rng(seed)
    ref = random_traj(rng)
    est = random_traj(rng)
    T = g.pose_to_matrix(np.array(G))
    ref2 = m.apply_sim3(ref, T[:3, :3], T[:3, 3])
    est2 = m.apply_sim3(est, T[:3, :3], T[:3, 3])
    for method in ("start", "se3", "sim3", "none"):
        a, b = m.ape(ref, est, method), m.ape(ref2, est2, method)
        assert b["translation"]["rmse"] == pytest.approx(a["translation"]["rmse"], rel=1e-6, abs=1e-8)
        assert b["rotation_deg"]["rmse"] == pytest.approx(a["rotation_deg"]["rmse"], rel=1e-6, abs=1e-6)
    a, b = m.rpe(ref, est, 2), m.rpe(ref2, est2, 2)
    assert b["translation"]["rmse"] == pytest.approx(a["translation"]["rmse"], rel=1e-6, abs=1e-8)
    k1 = m.kitti_segments(ref, est, lengths=(10.0, 20.0), step=2, by="time")
    k2 = m.kitti_segments(ref2, est2, lengths=(10.0, 20.0), step=2, by="time")
    assert k1["n_segments"] == k2["n_segments"]
    if k1["n_segments"]:
        assert k2["t_err_pct"] == pytest.approx(k1["t_err_pct"], rel=1e-6, abs=1e-8)
        assert k2["r_err_deg_per_m"] == pytest.approx(k1["r_err_deg_per_m"], rel=1e-6, abs=1e-8)
    # the paper's metric is planar: a motion in the plane (rotation about z) leaves it unchanged
    Tp = g.pose_to_matrix([G[0], G[1], G[2], 0.0, 0.0, G[5]])
    ref3 = m.apply_sim3(ref, Tp[:3, :3], Tp[:3, 3])
    est3 = m.apply_sim3(est, Tp[:3, :3], Tp[:3, 3])
    for method in ("start", "se2", "none"):
        p, q = m.paper_scores(ref, est, align_method=method), m.paper_scores(ref3, est3, align_method=method)
        assert q["rms_pos"] == pytest.approx(p["rms_pos"], rel=1e-6, abs=1e-8)
        assert q["rms_yaw_deg"] == pytest.approx(p["rms_yaw_deg"], rel=1e-6, abs=1e-6)


def test_ape_rotation_blocks_give_the_same_numbers(monkeypatch):
    rng = np.random.default_rng(7)
    ref, est = random_traj(rng, 101), random_traj(rng, 101)
    whole = m.ape(ref, est, "se3")["rotation_deg"]["errors"]
    monkeypatch.setattr(m, "APE_CHUNK", 7)
    blocks = m.ape(ref, est, "se3")["rotation_deg"]["errors"]
    np.testing.assert_array_equal(whole, blocks)
    # and both equal the matrix definition: angle of R_est_aligned^T R_ref
    a = m.align(ref, est, "se3")
    direct = np.degrees(m.rotation_angles(np.swapaxes(a.matrices()[:, :3, :3], 1, 2) @ ref.matrices()[:, :3, :3]))
    np.testing.assert_allclose(whole, direct, atol=1e-9)
