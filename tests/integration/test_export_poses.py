"""`refpath export --what scans` carries what the robot had as the initial poses (odometry
with gyro, else odometry), the truth only when asked for, and says which (issue 21, item 4)."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from backend.algorithms.trajectory import Trajectory
from backend.cli import app
from backend.dataset import Dataset, Manifest, Scans
from backend.formats.pointclouds import read_pointcloud
from backend.store import Store

runner = CliRunner()
N = 6


def _dataset(root, name="sim", gyro=True, odometry=True):
    """Three trajectories that differ by a known x offset, so each .pose tells where it came from."""
    t = np.arange(N) * 1.2
    truth = np.zeros((N, 6))
    truth[:, 0], truth[:, 5] = np.arange(N) * 2.0, np.linspace(0, 0.5, N)
    parts = {"truth": Trajectory(t, truth, indices=np.arange(N), name="truth")}
    sensors = ["scans", "truth"]
    if odometry:
        parts["odometry"] = Trajectory(t, truth + [10.0, 0, 0, 0, 0, 0], name="odometry")
        sensors.append("odometry")
    if gyro:
        parts["odometry_gyro"] = Trajectory(t, truth + [20.0, 0, 0, 0, 0, 0], name="odometry_gyro")
        sensors.append("odometry_gyro")
    rng = np.random.default_rng(0)
    scans = Scans.from_list([rng.normal(scale=5, size=(30, 3)).astype(np.float32) for _ in range(N)])
    ds = Dataset(Manifest(name=name, n_scans=N, simulated=True, sensors=sensors), scan_timestamps=t,
                 scans=scans, **parts)
    Store(root).write_dataset(ds)
    return Store(root).path(name)


def _export(folder, out, *extra, json_out=True):
    r = runner.invoke(app, ["export", str(folder), str(out), "--what", "scans", "--format", "uos", "--no-progress",
                            *map(str, extra), *(["--json"] if json_out else [])])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout) if json_out else " ".join(r.stderr.split())


def _pose_x(out):
    return [read_pointcloud(out / f"scan{i:03d}.3d").pose[0] for i in range(N)]


def test_uos_scans_carry_the_robots_odometry_by_default_and_truth_only_when_named(tmp_path):
    folder = _dataset(tmp_path / "store")
    d = _export(folder, tmp_path / "default")
    assert d["trajectory"] == "odometry_gyro"
    np.testing.assert_allclose(_pose_x(tmp_path / "default"), np.arange(N) * 2.0 + 20.0, atol=1e-4)
    line = _export(folder, tmp_path / "said", json_out=False)
    assert "(.pose files: odometry_gyro)" in line, line
    d = _export(folder, tmp_path / "truth", "--trajectory", "truth")
    assert d["trajectory"] == "truth"
    np.testing.assert_allclose(_pose_x(tmp_path / "truth"), np.arange(N) * 2.0, atol=1e-4)
    line = _export(folder, tmp_path / "truth2", "--trajectory", "truth", json_out=False)
    assert "(.pose files: truth, the answer, not what the robot had)" in line, line
    # a merged cloud is moved by the robot's poses too
    r = runner.invoke(app, ["export", str(folder), str(tmp_path / "m.xyz"), "--what", "scans", "--merge",
                            "--no-progress"])
    assert r.exit_code == 0 and "(poses: odometry_gyro)" in " ".join(r.stderr.split()), r.output


def test_without_gyro_odometry_and_without_any_odometry(tmp_path):
    folder = _dataset(tmp_path / "a", gyro=False)
    assert _export(folder, tmp_path / "odo")["trajectory"] == "odometry"
    np.testing.assert_allclose(_pose_x(tmp_path / "odo"), np.arange(N) * 2.0 + 10.0, atol=1e-4)
    folder = _dataset(tmp_path / "b", name="truth-only", gyro=False, odometry=False)
    line = _export(folder, tmp_path / "none", json_out=False)
    assert "(.pose files: zero, the dataset has no odometry)" in line, line
    np.testing.assert_allclose(_pose_x(tmp_path / "none"), 0.0)  # never the truth unasked
    r = runner.invoke(app, ["export", str(folder), str(tmp_path / "m.xyz"), "--what", "scans", "--merge",
                            "--no-progress"])
    assert r.exit_code == 2 and "--trajectory truth" in " ".join(r.stderr.split()), r.output
    r = runner.invoke(app, ["export", str(folder), str(tmp_path / "x"), "--what", "scans", "--format", "xyz",
                            "--trajectory", "truth", "--no-progress"])
    assert r.exit_code == 2 and "carry no pose" in " ".join(r.stderr.split()), r.output
