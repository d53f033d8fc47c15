"""The metrics on the real files: agreement with evo (its API and its published numbers) and
the relation metric on the Radish logs checked against a direct, loop-based computation."""

import bz2
import math

import numpy as np
import pytest

from backend.algorithms import geometry as g
from backend.algorithms import metrics as m
from backend.algorithms.trajectory import Trajectory
from tests.conftest import real_file

evo_sync = pytest.importorskip("evo.core.sync")
from evo.core import metrics as evo_metrics
from evo.tools import file_interface


def read_tum_local(path):
    """Our own TUM reading, independent of backend.formats (which another module owns)."""
    a = np.loadtxt(path, comments="#")
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :3] = g.rot_from_quat(a[:, 4:8])
    T[:, :3, 3] = a[:, 1:4]
    return Trajectory.from_matrices(a[:, 0], T, name=str(path))


def evo_ape(ref_path, est_path, sim3, relation):
    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = evo_sync.associate_trajectories(ref, est, max_diff=0.01)
    est.align(ref, correct_scale=sim3)
    ape = evo_metrics.APE(relation)
    ape.process_data((ref, est))
    return ape.get_all_statistics(), ref.num_poses


CASES = [
    # files, alignment, evo 1.38.1's published translation figures
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt", "se3",
     {"rmse": 0.013470, "max": 0.034760, "mean": 0.012024}, 2.0577),
    ("fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt", "sim3", {"rmse": 0.006123}, None),
]


@pytest.mark.parametrize("ref_name,est_name,method,published,published_rot", CASES)
def test_ape_agrees_with_evo(ref_name, est_name, method, published, published_rot):
    ref_p, est_p = real_file(f"trajectories/{ref_name}"), real_file(f"trajectories/{est_name}")
    ours = m.ape(read_tum_local(ref_p), read_tum_local(est_p), method, max_diff=0.01)
    theirs, n = evo_ape(ref_p, est_p, method == "sim3", evo_metrics.PoseRelation.translation_part)
    assert ours["n"] == n
    for k in ("rmse", "mean", "median", "max", "min", "std", "sse"):
        assert ours["translation"][k] == pytest.approx(theirs[k], rel=1e-6), k
    for k, v in published.items():
        assert ours["translation"][k] == pytest.approx(v, abs=5e-7), k  # printed to 6 decimals
    rot, _ = evo_ape(ref_p, est_p, method == "sim3", evo_metrics.PoseRelation.rotation_angle_deg)
    for k in ("rmse", "mean", "median", "max", "min", "std"):
        assert ours["rotation_deg"][k] == pytest.approx(rot[k], rel=1e-6), k
    if published_rot is not None:
        assert ours["rotation_deg"]["rmse"] == pytest.approx(published_rot, abs=5e-5)


@pytest.mark.parametrize("delta,unit,all_pairs", [(1, "frames", False), (10, "frames", True),
                                                  (0.1, "m", False), (0.2, "m", True)])
def test_rpe_agrees_with_evo(delta, unit, all_pairs):
    ref_p = real_file("trajectories/freiburg1_xyz-groundtruth.txt")
    est_p = real_file("trajectories/freiburg1_xyz-rgbdslam.txt")
    ours = m.rpe(read_tum_local(ref_p), read_tum_local(est_p), delta, unit, all_pairs=all_pairs)
    ref = file_interface.read_tum_trajectory_file(str(ref_p))
    est = file_interface.read_tum_trajectory_file(str(est_p))
    ref, est = evo_sync.associate_trajectories(ref, est, max_diff=0.01)
    evo_unit = evo_metrics.Unit.frames if unit == "frames" else evo_metrics.Unit.meters
    for rel, key in ((evo_metrics.PoseRelation.translation_part, "translation"),
                     (evo_metrics.PoseRelation.rotation_angle_deg, "rotation_deg")):
        rpe = evo_metrics.RPE(rel, delta, evo_unit, all_pairs=all_pairs)
        rpe.process_data((ref, est))
        st = rpe.get_all_statistics()
        assert ours["n"] == len(rpe.error)
        for k in ("rmse", "mean", "median", "max", "min"):
            assert ours[key][k] == pytest.approx(st[k], rel=1e-6), (key, k)


# ----------------------------------------------------------------- relations (Kümmerle et al. 2009)

def read_flaser_odometry(path):
    """(timestamps, x y theta) of the FLASER records: the odometry pose at each scan's time."""
    ts, od = [], []
    with bz2.open(path, "rt") as f:
        for line in f:
            w = line.split()
            if w and w[0] == "FLASER":
                rest = w[2 + int(w[1]):]
                od.append((float(rest[3]), float(rest[4]), float(rest[5])))
                ts.append(float(rest[6]))  # ipc_timestamp: the relations use it
    return ts, od


def direct_relation_metric(ts, od, relations_path):
    """A plain loop in SE(2), exact timestamp lookup: what the metric means, written out."""
    pose_at = dict(zip(ts, od))
    te, re = [], []
    with open(relations_path) as f:
        for line in f:
            w = line.split()
            if not w or w[0].startswith("#"):
                continue
            t1, t2, x, y, yaw = float(w[0]), float(w[1]), float(w[2]), float(w[3]), float(w[7])
            x1, y1, th1 = pose_at[t1]
            x2, y2, th2 = pose_at[t2]
            c, s = math.cos(th1), math.sin(th1)
            dx, dy = c * (x2 - x1) + s * (y2 - y1), -s * (x2 - x1) + c * (y2 - y1)
            dth = th2 - th1
            te.append(math.hypot(dx - x, dy - y))
            a = (dth - yaw + math.pi) % (2 * math.pi) - math.pi
            re.append(abs(math.degrees(a)))

    def mean_std(v):
        mu = sum(v) / len(v)
        return mu, math.sqrt(sum((a - mu) ** 2 for a in v) / len(v))

    return len(te), mean_std(te), mean_std(re), mean_std([a * a for a in te]), mean_std([a * a for a in re])


def read_relations_local(path):
    a = np.loadtxt(path, comments="#")
    return a[:, 0], a[:, 1], a[:, 2:8]


@pytest.mark.parametrize("name,n_expected", [("intel", 2984), ("aces", 1279)])
def test_relation_metric_log_odometry_matches_direct_computation(name, n_expected):
    log, rel_p = real_file(f"radish/{name}.clf.bz2"), real_file(f"radish/{name}.relations")
    ts, od = read_flaser_odometry(log)
    n, (tm, tsd), (rm, rsd), (t2m, t2sd), (r2m, r2sd) = direct_relation_metric(ts, od, rel_p)
    assert n == n_expected
    traj = m.planar_trajectory(ts, od)
    for lookup in ("interpolate", "nearest"):
        r = m.relation_errors(traj, read_relations_local(rel_p), lookup=lookup, max_diff=1e-6)
        assert r["n"] == n and r["n_skipped"] == 0
        got = [r["trans_mean"], r["trans_std"], r["rot_mean_deg"], r["rot_std_deg"],
               r["trans2_mean"], r["trans2_std"], r["rot2_mean_deg2"], r["rot2_std_deg2"]]
        np.testing.assert_allclose(got, [tm, tsd, rm, rsd, t2m, t2sd, r2m, r2sd], rtol=1e-9)
    assert r["trans_mean"] > 0 and r["rot_mean_deg"] > 0


def kitti_devkit_direct(gt, est, lengths, step=10):
    """The KITTI devkit's calcSequenceErrors written out as loops (independent of metrics.py)."""
    dist = [0.0]
    for i in range(1, len(gt)):
        dist.append(dist[-1] + float(np.linalg.norm(gt[i][:3, 3] - gt[i - 1][:3, 3])))
    t_errs, r_errs = [], []
    for first in range(0, len(gt), step):
        for L in lengths:
            last = next((i for i in range(first, len(dist)) if dist[i] > dist[first] + L), -1)
            if last == -1:
                continue
            dg = np.linalg.inv(gt[first]) @ gt[last]
            de = np.linalg.inv(est[first]) @ est[last]
            E = np.linalg.inv(de) @ dg
            t_errs.append(float(np.linalg.norm(E[:3, 3])) / L)
            c = max(min(0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0), 1.0), -1.0)
            r_errs.append(math.acos(c) / L)
    return len(t_errs), 100 * sum(t_errs) / len(t_errs), math.degrees(sum(r_errs) / len(r_errs))


def test_kitti_segments_match_devkit_loops_on_real_trajectory():
    ref = read_tum_local(real_file("trajectories/freiburg1_xyz-groundtruth.txt"))
    est = read_tum_local(real_file("trajectories/freiburg1_xyz-rgbdslam.txt"))
    r, e = m.associate(ref, est, "time", 0.01)
    lengths = (0.5, 1.0, 2.0)  # a desk-sized trajectory: KITTI's 100..800 m would give no segment
    ours = m.kitti_segments(r, e, lengths=lengths, by="index")
    n, t_pct, r_dpm = kitti_devkit_direct(r.matrices(), e.matrices(), lengths)
    assert ours["n_segments"] == n > 0
    assert ours["t_err_pct"] == pytest.approx(t_pct, rel=1e-9)
    assert ours["r_err_deg_per_m"] == pytest.approx(r_dpm, rel=1e-6)


def test_relations_cli_with_a_trajectory_file_equals_log_odometry(tmp_path):
    import json

    from typer.testing import CliRunner

    from backend.cli import app
    from backend.formats.trajectories import write_trajectory

    log, rel_p = real_file("radish/aces.clf.bz2"), real_file("radish/aces.relations")
    ts, od = read_flaser_odometry(log)
    path = write_trajectory(m.planar_trajectory(ts, od), tmp_path / "odo.tum")
    runner = CliRunner()
    a = m.relation_errors(m.planar_trajectory(ts, od), read_relations_local(rel_p))
    b = runner.invoke(app, ["relations", str(log), str(rel_p), "--trajectory", str(path), "--json"])
    assert b.exit_code == 0, b.output
    b = json.loads(b.stdout)
    assert a["n"] == b["n"] == 1279
    assert b["trans_mean"] == pytest.approx(a["trans_mean"], rel=1e-6)
    assert b["rot_mean_deg"] == pytest.approx(a["rot_mean_deg"], rel=1e-6)
