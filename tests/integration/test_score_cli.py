"""`refpath ape|rpe|relations` on the real files: the JSON contract and clear errors."""

import json

import pytest
from typer.testing import CliRunner

from backend.cli import app
from tests.conftest import real_file

runner = CliRunner()


def run_json(*args):
    r = runner.invoke(app, [*map(str, args), "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_ape_se3_json_matches_evo_published():
    d = run_json("ape", real_file("trajectories/freiburg1_xyz-groundtruth.txt"),
                 real_file("trajectories/freiburg1_xyz-rgbdslam.txt"), "--ref-format", "tum", "--est-format", "tum",
                 "--align", "se3", "--max-diff", "0.01", "--rotation")
    assert {"rmse", "mean", "median", "max", "min", "std", "n"} <= set(d)
    assert d["rmse"] == pytest.approx(0.013470, abs=5e-7) and d["max"] == pytest.approx(0.034760, abs=5e-7)
    assert d["mean"] == pytest.approx(0.012024, abs=5e-7) and d["n"] == 785
    assert d["rotation"]["rmse"] == pytest.approx(2.0577, abs=5e-5) and d["rotation"]["unit"] == "deg"


def test_ape_sim3_default_association():
    d = run_json("ape", real_file("trajectories/fr2_desk_groundtruth.txt"),
                 real_file("trajectories/fr2_desk_ORB.txt"), "--align", "sim3")
    assert d["rmse"] == pytest.approx(0.006123, abs=5e-7)
    assert "rotation" not in d


def test_rpe_json():
    d = run_json("rpe", real_file("trajectories/freiburg1_xyz-groundtruth.txt"),
                 real_file("trajectories/freiburg1_xyz-rgbdslam.txt"), "--delta", "1", "--delta-unit", "m")
    assert d["n"] > 0 and d["rmse"] > 0 and d["rotation"]["rmse"] > 0


def test_relations_intel_log_odometry():
    d = run_json("relations", real_file("radish/intel.clf.bz2"), real_file("radish/intel.relations"))
    assert d["n"] == 2984 and d["n_skipped"] == 0
    for k in ("trans_mean", "trans_std", "rot_mean_deg", "rot_std_deg", "trans2_mean", "rot2_mean_deg2"):
        assert d[k] > 0


def test_ape_bad_alignment_and_missing_file_are_clear_errors(tmp_path):
    gt = real_file("trajectories/freiburg1_xyz-groundtruth.txt")
    r = runner.invoke(app, ["ape", str(gt), str(gt), "--align", "affine", "--json"])
    assert r.exit_code == 2 and "affine" in r.output and r.stdout == ""
    r = runner.invoke(app, ["ape", str(gt), str(tmp_path / "nope.txt"), "--json"])
    assert r.exit_code == 2 and "nope.txt" in r.output
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 x 0 0 0 1\n")
    r = runner.invoke(app, ["ape", str(gt), str(bad), "--est-format", "tum", "--json"])
    assert r.exit_code == 2 and "bad.txt" in r.output


def test_ape_by_scan_index_on_3dtk_frames(tmp_path):
    """A SLAM result as 3DTK .frames (scan indices, no times) against a CSV reference by index."""
    import numpy as np

    from backend.algorithms import geometry as g
    from backend.algorithms.trajectory import Trajectory
    from backend.formats import trajectories as fmt

    n = 12
    p = np.zeros((n, 6))
    p[:, 0], p[:, 1], p[:, 5] = np.arange(n) * 2.0, np.sin(np.arange(n)), np.linspace(0, 1, n)
    ref = Trajectory(np.arange(n) * 1.2, p, indices=np.arange(n))
    # the estimate in its own frame (starts at the origin) with 0.5 m of error at the last scan
    est_p = g.matrix_to_pose(np.linalg.inv(g.pose_to_matrix(p[0])) @ g.pose_to_matrix(p))
    est_p[-1, 0] += 0.5
    fmt.write_trajectory(ref, tmp_path / "ref.csv")
    fmt.write_trajectory(Trajectory(np.zeros(n), est_p, indices=np.arange(n)), tmp_path / "slam", fmt="frames")
    d = run_json("ape", tmp_path / "ref.csv", tmp_path / "slam", "--est-format", "frames", "--by", "index",
                 "--align", "start")
    assert d["n"] == n
    assert d["max"] == pytest.approx(0.5, abs=1e-4) and d["median"] == pytest.approx(0, abs=1e-4)
