"""`refpath register` on the real uos scan and `refpath run slam` on a small synthetic dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.algorithms import geometry as g
from backend.cli import app
from tests.conftest import real_file
from tests.unit.slam_world import drifting_odometry, make_scans, square_path, world_points

runner = CliRunner()


def run(*args, ok=True):
    r = runner.invoke(app, [str(a) for a in args])
    if ok:
        assert r.exit_code == 0, f"exit {r.exit_code}\nstdout: {r.stdout}\nstderr: {r.stderr}\n{r.exception!r}"
    return r


def test_register_recovers_known_transform_of_scan000(tmp_path):
    from backend.formats.pointclouds import read_pointcloud, write_pointcloud

    path = real_file("uos/scan000.3d")
    pts = read_pointcloud(path).points.astype(np.float64)
    T = g.pose_to_matrix([0.8, -0.5, 0.1, np.radians(2.0), np.radians(-1.5), np.radians(12.0)])
    rng = np.random.default_rng(0)
    src = g.transform_points(g.invert(T), pts[rng.random(len(pts)) < 0.7])  # another sample of the scene
    src += rng.normal(0, 0.002, src.shape)
    src_file = write_pointcloud(tmp_path / "moved.xyz", src.astype(np.float32))
    r = run("register", src_file, path, "--json")
    out = json.loads(r.stdout)
    E = g.invert(T) @ np.asarray(out["transform"])
    assert np.linalg.norm(E[:3, 3]) < 0.01
    assert np.degrees(g.rotation_angle(E[:3, :3])) < 0.1
    assert out["converged"] and out["pairs"] > 10000 and out["rmse"] < 0.02 and out["iterations"] > 0


def test_register_reports_a_missing_file(tmp_path):
    r = run("register", tmp_path / "nope.3d", tmp_path / "nope2.3d", "--json", ok=False)
    assert r.exit_code == 2 and "nope.3d" in r.stderr


@pytest.fixture(scope="module")
def synth_store(tmp_path_factory):
    from backend.algorithms.trajectory import Trajectory
    from backend.dataset import Dataset, Manifest, Scans
    from backend.store import Store

    rng = np.random.default_rng(7)
    W = world_points(rng, density=10)
    P = square_path(14)
    scans = make_scans(W, P, rng, keep=0.3)
    t = np.arange(len(P)) * 1.2
    O = drifting_odometry(P, rng)
    ds = Dataset(Manifest("synth", len(P), sensors=["scans", "odometry", "truth"], simulated=True), t,
                 scans=Scans.from_list(scans), odometry=Trajectory(t, O), truth=Trajectory(t, P))
    root = tmp_path_factory.mktemp("store")
    store = Store(root)
    store.write_dataset(ds)
    return store, P, t


@pytest.mark.parametrize("strategy", ["pairwise-lum", "odometry"])
def test_run_slam_writes_tum_and_artifact(synth_store, strategy, tmp_path):
    store, P, t = synth_store
    out = tmp_path / "path.txt"
    r = run("run", "slam", store.path("synth"), "--strategy", strategy, "--out", out, "--json", "--quiet",
            "--run-id", f"test-{strategy}")
    summary = json.loads(r.stdout)
    assert summary["n_scans"] == len(P) and summary["run_id"] == f"test-{strategy}"
    rows = np.loadtxt(out)
    np.testing.assert_allclose(rows[:, 0], t)  # the scans' own timestamps
    kind = "slam" if strategy == "pairwise-lum" else "baseline"  # as the slam job stores them
    assert summary["kind"] == kind
    arrays, meta = store.read_artifact("synth", kind, f"test-{strategy}")
    assert arrays["poses"].shape == (len(P), 6) and meta["strategy"] == strategy and meta["frame"] == "odometry"
    if strategy == "pairwise-lum":
        err = np.linalg.norm(arrays["poses"][:, :2] - P[:, :2], axis=1).max()
        assert err < 0.1
        assert "history_poses" in arrays and arrays["timing_icp"].shape == (len(P),)


def test_run_slam_refuses_unknown_strategy(synth_store):
    store, _, _ = synth_store
    r = run("run", "slam", store.path("synth"), "--strategy", "magic", ok=False)
    assert r.exit_code == 2 and "magic" in r.stderr


def test_run_slam_takes_settings_and_names_a_bad_one(synth_store):
    store, _, _ = synth_store
    r = run("run", "slam", store.path("synth"), "--strategy", "pairwise-icp", "--json", "--quiet", "--no-store",
            "--set", "method=point", "--set", "stages=((0.4, 30),)", "--set", "min_pairs=12")
    cfg = json.loads(r.stdout)["config"]
    assert cfg["method"] == "point" and cfg["stages"] == [[0.4, 30]] and cfg["min_pairs"] == 12
    for bad, says in (("no_such=1", "no_such: not a SLAM setting"), ("normal_k=2.5", "normal_k: expected int"),
                      ("deskew_sweep=fast", "deskew_sweep: expected float"), ("voxel", "expected KEY=VALUE")):
        r = run("run", "slam", store.path("synth"), "--strategy", "pairwise-icp", "--quiet", "--no-store",
                "--set", bad, ok=False)
        assert r.exit_code == 2 and says in r.stderr, (bad, r.stderr)


def test_run_slam_on_imported_intel_runs_the_records_as_taken(tmp_path):
    """Intel stamps 631 records before their predecessor. `refpath run slam` runs the scans in
    recording order from each record's own odometry pose, so the strategy sees the stamps go
    back (and skips the deskew it cannot time), and the TUM file is in time order."""
    from backend.store import Store

    log = real_file("radish/intel.clf.bz2")
    store = Store(tmp_path / "store")
    run("import", "carmen", log, "--name", "intel", "--store", store.root, "--json")
    n = 400  # records 27, 133, 138, ... are stamped before their predecessor
    out = tmp_path / "intel.txt"
    r = run("run", "slam", store.path("intel"), "--strategy", "pairwise-icp", "--scans", n, "--set",
            "deskew_sweep=0.0067", "--out", out, "--json", "--quiet", "--no-store")
    summary = json.loads(r.stdout)
    assert summary["n_scans"] == n
    assert any("timestamps go back in processing order" in note for note in summary["notes"]), summary
    rows = np.loadtxt(out)
    assert np.all(np.diff(rows[:, 0]) >= 0)
    # the first n records as taken, written in time order
    ds = store.read_dataset("intel", parts=["scan_odometry"])
    np.testing.assert_allclose(np.sort(ds.scan_odometry.timestamps[:n]), rows[:, 0])


def test_a_baseline_stored_by_run_slam_is_one_row_in_compare(synth_store):
    """`run slam --strategy odometry` stores the run as a baseline (as the slam job does), so the
    runs that compare and report load have one Odometry row, not a second one ranked as a strategy;
    an older artifact stored as kind slam is recognised by its strategy too."""
    from backend.runs import BASELINE_NAMES, load_runs

    store, P, _ = synth_store
    run("run", "slam", store.path("synth"), "--strategy", "odometry", "--json", "--quiet", "--run-id", "odo")
    arrays, meta = store.read_artifact("synth", "baseline", "odo")
    store.write_artifact("synth", "slam", "odo-old", arrays, {k: v for k, v in meta.items() if k != "frame"})
    runs = load_runs("synth", store=store)
    label = BASELINE_NAMES["odometry"]
    assert label in runs.methods and runs.kinds[label] == "baseline"
    assert not [m for m in runs.methods if "odo" in m and m != label], list(runs.methods)
