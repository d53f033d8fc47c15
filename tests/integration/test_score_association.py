"""`refpath ape|rpe` refuse a thin association (naming both counts and the way out) and
report how many poses they used out of how many (issue 21, item 3)."""

import json

import numpy as np
from typer.testing import CliRunner

from backend.algorithms.trajectory import Trajectory
from backend.cli import app
from backend.formats.trajectories import write_trajectory
from tests.conftest import real_file

runner = CliRunner()


def _files(tmp_path, n=120):
    t = np.arange(n) * 1.2  # the simulator's truth: a scan every 1.2 s
    p = np.zeros((n, 6))
    p[:, 0], p[:, 1], p[:, 5] = np.arange(n) * 0.8, 3 * np.sin(t / 10), np.linspace(0, 3, n)
    write_trajectory(Trajectory(t, p, name="truth"), tmp_path / "truth.tum")
    q = p.copy()
    q[:, :2] += np.random.default_rng(0).normal(0, 0.05, (n, 2))
    write_trajectory(Trajectory(np.zeros(n), q, indices=np.arange(n)), tmp_path / "slam", fmt="frames")
    return tmp_path / "truth.tum", tmp_path / "slam"


def test_ape_on_an_index_stamped_frames_folder_is_an_error_with_both_counts(tmp_path):
    truth, slam = _files(tmp_path)
    for cmd in ("ape", "rpe"):
        r = runner.invoke(app, [cmd, str(truth), str(slam), "--json"])
        assert r.exit_code == 2 and r.stdout == "", r.output
        err = " ".join(r.stderr.split())  # rich wraps at 80 columns
        assert "paired 20 of the 120 poses of truth" in err and "20 of the 120 poses of slam" in err, err
        assert "--by index" in err and "--min-matched 0.16" in err, err
    d = json.loads(runner.invoke(app, ["ape", str(truth), str(slam), "--by", "index", "--json"]).stdout)
    assert (d["n"], d["n_ref"], d["n_est"]) == (120, 120, 120) and d["rmse"] < 0.2
    d = json.loads(runner.invoke(app, ["ape", str(truth), str(slam), "--min-matched", "0.16", "--json"]).stdout)
    assert (d["n"], d["n_ref"], d["n_est"], d["min_matched"]) == (20, 120, 120, 0.16)
    r = runner.invoke(app, ["ape", str(truth), str(slam), "--by", "index"])
    assert r.exit_code == 0 and "poses: 120 scored; paired 120 of the reference's 120 and the estimate's 120" in r.stdout


def test_counts_on_real_tum_files():
    gt = real_file("trajectories/freiburg1_xyz-groundtruth.txt")
    est = real_file("trajectories/freiburg1_xyz-rgbdslam.txt")
    n_gt = sum(1 for ln in gt.read_text().splitlines() if ln.strip() and not ln.startswith("#"))
    n_est = sum(1 for ln in est.read_text().splitlines() if ln.strip() and not ln.startswith("#"))
    d = json.loads(runner.invoke(app, ["ape", str(gt), str(est), "--json"]).stdout)
    assert (d["n"], d["n_ref"], d["n_est"]) == (785, n_gt, n_est)
    d = json.loads(runner.invoke(app, ["rpe", str(gt), str(est), "--json"]).stdout)
    assert (d["n_matched"], d["n_ref"], d["n_est"]) == (785, n_gt, n_est) and d["n"] == 784
