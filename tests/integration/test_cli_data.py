"""`refpath import`, `datasets`, `export` on the real files of ../shared/data."""

from __future__ import annotations

import bz2
import json
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.cli import app
from backend.store import Store
from tests.conftest import real_file

runner = CliRunner()


class Result:
    """exit_code, stdout, and stderr with rich's line wrapping undone (it wraps at 80 columns)."""

    def __init__(self, r):
        self.exit_code, self.stdout, self.exception = r.exit_code, r.stdout, r.exception
        self.stderr = r.stderr.replace("\n", "")


def run(*args, ok=True):
    r = runner.invoke(app, [str(a) for a in args])
    if ok:
        assert r.exit_code == 0, f"exit {r.exit_code}\nstdout: {r.stdout}\nstderr: {r.stderr}\n{r.exception!r}"
    return Result(r)


def run_json(*args):
    r = run(*args, "--json")
    return json.loads(r.stdout)  # the whole stdout is one JSON object


@pytest.fixture(scope="module")
def aces(tmp_path_factory):
    """The ACES CARMEN log imported once into a module-wide store."""
    log = real_file("radish/aces.clf.bz2")
    root = tmp_path_factory.mktemp("store") / "datasets"
    info = run_json("import", "carmen", log, "--name", "aces", "--store", root, "--no-progress")
    return Store(root), info, log


def test_import_carmen_makes_one_scan_per_flaser_record(aces):
    store, info, log = aces
    assert info["name"] == "aces" and info["n_scans"] == 7374  # FLASER records (CARMEN-FORMAT.md stats)
    assert info["sensors"] == ["scans", "odometry", "scan_odometry"] and info["scan_kind"] == "2d"
    assert info["provenance"]["format"] == "carmen" and info["provenance"]["n_odom_records"] == 7375
    ds = store.read_dataset("aces")
    assert len(ds.odometry) == 7375
    # timestamps are each record's own ipc_timestamp, and the odometry is the ODOM records 6D
    flaser, odom = [], []
    with bz2.open(log, "rt") as f:
        for line in f:
            tok = line.split()
            if tok and tok[0] == "FLASER":
                flaser.append(tok)
            elif tok and tok[0] == "ODOM":
                odom.append(tok)
            if len(flaser) >= 5 and len(odom) >= 5:
                break
    assert np.array_equal(ds.scan_timestamps[:5], [float(t[-3]) for t in flaser])
    assert np.array_equal(ds.odometry.timestamps[:5], [float(t[-3]) for t in odom])
    x, y, th = (float(v) for v in odom[0][1:4])
    assert np.array_equal(ds.odometry.poses[0], [x, y, 0, 0, 0, th])
    # points: z = 0, range in (0, 50) m (50.00 m is the log's "no echo" reading, dropped)
    p0 = np.asarray(ds.scans[0])
    r0 = np.array([float(v) for v in flaser[0][2:182]])
    assert len(p0) == int(((r0 > 0) & (r0 < 50.0)).sum())
    assert np.all(ds.scans.points[:, 2] == 0)
    rng = np.hypot(ds.scans.points[:, 0], ds.scans.points[:, 1])
    assert rng.max() < 50.0 and rng.min() > 0.3
    assert info["provenance"]["max_range"] == 50.0
    # beam 90 of 180 looks straight ahead (x), the first beam to the right (-y)
    assert p0[0, 1] == pytest.approx(-r0[0], abs=1e-4) and abs(p0[0, 0]) < 1e-4


def test_carmen_scan_times_match_the_relations(aces):
    from backend.formats.carmen import read_relations

    store, _, _ = aces
    rel = read_relations(real_file("radish/aces.relations"))
    t = store.read_dataset("aces", parts=[]).scan_timestamps
    stamps = np.unique(np.concatenate([rel.t1, rel.t2]))
    assert np.isin(stamps, t).all()  # exactly: the relations name the records by their own stamps


def test_datasets_json_lists_the_import(aces, tmp_path):
    store, _, _ = aces
    d = run_json("datasets", "--store", store.root)
    assert d["store"] == store.root and d["broken"] == []
    (row,) = d["datasets"]
    assert row["name"] == "aces" and row["n_scans"] == 7374 and row["sensors"] == ["scans", "odometry", "scan_odometry"]
    assert row["simulated"] is False and row["source"].endswith("aces.clf.bz2") and row["format"] == "carmen"
    assert row["n_points"] == int(store.read_dataset("aces", parts=["scans"]).scans.offsets[-1])
    assert row["n_artifacts"] == 0 and row["bytes"] > row["n_points"] * 12
    table = run("datasets", "--store", store.root).stdout
    assert "aces" in table and "7374" in table
    assert run_json("datasets", "--store", tmp_path / "empty")["datasets"] == []
    # a broken dataset is listed apart, with the reason
    broken = Store(tmp_path / "s")
    broken.write_dataset(make_map_only("ok"))
    broken.write_dataset(make_map_only("bad"))
    (tmp_path / "s" / "bad" / "manifest.json").write_text("{")
    d = run_json("datasets", "--store", tmp_path / "s")
    assert [r["name"] for r in d["datasets"]] == ["ok"]
    assert d["broken"][0]["name"] == "bad" and "bad JSON" in d["broken"][0]["error"]


def make_map_only(name):
    from backend.dataset import Dataset, Manifest, ReferenceMap

    seg = np.array([[0.0, 0, 1, 0], [1, 0, 1, 1]])
    return Dataset(Manifest(name, 0), np.zeros(0), map=ReferenceMap(seg, np.zeros(2, np.int32)))


def test_export_trajectory_formats_round_trip(aces, tmp_path):
    from backend.formats.trajectories import read_trajectory

    store, _, _ = aces
    folder = store.path("aces")  # export accepts a dataset folder as well as a name
    odo = store.read_dataset("aces", parts=["odometry"]).odometry
    out = run_json("export", folder, tmp_path / "odo.txt", "--what", "trajectory", "--format", "tum")
    assert out["trajectory"] == "odometry" and out["n_poses"] == 7375
    back = read_trajectory(tmp_path / "odo.txt", "tum")
    assert len(back) == 7375
    np.testing.assert_allclose(back.timestamps, odo.timestamps, atol=1e-6)
    np.testing.assert_allclose(back.poses[:, :2], odo.poses[:, :2], atol=1e-6)
    run("export", folder, tmp_path / "scans.csv", "--what", "trajectory", "--at-scans")
    at = read_trajectory(tmp_path / "scans.csv", "csv")
    assert len(at) == 7374
    run("export", folder, tmp_path / "odo.kitti", "--what", "trajectory", "--trajectory", "odometry")
    assert len((tmp_path / "odo.kitti").read_text().splitlines()) == 7375
    r = run("export", folder, tmp_path / "t.txt", "--what", "trajectory", "--trajectory", "truth", ok=False)
    assert r.exit_code == 2 and "no truth trajectory" in r.stderr
    r = run("export", folder, tmp_path / "odo.txt", "--what", "trajectory", ok=False)
    assert r.exit_code == 2 and "already exists" in r.stderr


def test_export_scans_per_scan_files_and_merged(aces, tmp_path):
    from backend.formats.pointclouds import read_pointcloud

    store, _, _ = aces
    folder = store.path("aces")
    ds = store.read_dataset("aces", parts=["scans"])
    out = run_json("export", folder, tmp_path / "xyz", "--what", "scans", "--format", "xyz", "--scans", "2-4,10",
                   "--no-progress")
    assert out["n_scans"] == 4
    assert sorted(os.listdir(tmp_path / "xyz")) == ["scan001.xyz", "scan002.xyz", "scan003.xyz", "scan009.xyz"]
    back = read_pointcloud(tmp_path / "xyz" / "scan009.xyz")
    np.testing.assert_allclose(back.points, ds.scans[9], atol=1e-5)
    run("export", folder, tmp_path / "uos", "--what", "scans", "--scans", "1", "--no-progress")
    u = read_pointcloud(tmp_path / "uos" / "scan000.3d")
    np.testing.assert_allclose(u.points, ds.scans[0], atol=1e-4)
    assert u.pose is not None  # the odometry at the scan time
    out = run_json("export", folder, tmp_path / "m.ply", "--what", "scans", "--merge", "--scans", "1-20",
                   "--no-progress")
    assert out["n_points"] == int(ds.scans.offsets[20]) and out["trajectory"] == "odometry"
    assert len(read_pointcloud(tmp_path / "m.ply").points) == out["n_points"]
    r = run("export", folder, tmp_path / "one.xyz", "--what", "scans", ok=False)
    assert r.exit_code == 2 and "add --merge" in r.stderr
    r = run("export", folder, tmp_path / "bad", "--what", "scans", "--scans", "7000-8000", ok=False)
    assert r.exit_code == 2 and "outside scans 1..7374" in r.stderr
    assert not (tmp_path / "bad").exists()


def test_import_map_osm_and_export_it(store_dir, tmp_path):
    from backend.formats.maps import read_map

    osm = real_file("osm/hannover0.osm")
    info = run_json("import", "map", osm, "--name", "hannover")
    assert info["n_scans"] == 0 and info["sensors"] == ["map"] and info["n_segments"] > 39
    assert info["crs"] == "EPSG:31467" and info["offset"] == [3548500.0, 5806400.0]
    assert info["provenance"]["n_buildings"] == 39
    ds = Store().read_dataset("hannover")  # the default store of the settings
    assert ds.map.n_buildings == 39
    out = run_json("export", "hannover", tmp_path / "m.txt", "--what", "map", "--format", "segments")
    assert out["n_segments"] == len(ds.map.segments)
    assert _same_segments(read_map(tmp_path / "m.txt", "segments").map.segments, ds.map.segments)
    run("export", "hannover", tmp_path / "m.geojson", "--what", "map")
    gj = read_map(tmp_path / "m.geojson")
    assert gj.map.n_buildings == 39
    assert _same_segments(gj.map.segments, ds.map.segments)


def _same_segments(a, b, tol=1e-3) -> bool:
    """The same set of segments (readers may regroup them by building), either direction."""
    from scipy.spatial import cKDTree

    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    tree = cKDTree(np.vstack([b, b[:, [2, 3, 0, 1]]]))
    return bool(tree.query(a)[0].max() < tol)


def test_import_uos_folder_with_attached_map(store_dir):
    folder = real_file("uos/scan000.3d").parent
    info = run_json("import", "uos", folder, "--name", "uos1", "--map", real_file("osm/hannover0.osm"))
    assert info["n_scans"] == 1 and info["n_points"] == 81360
    assert info["sensors"] == ["scans", "odometry", "map"]
    assert info["crs"] == "EPSG:31467" and info["provenance"]["map"]["n_buildings"] == 39
    ds = Store().read_dataset("uos1")
    assert ds.odometry.indices.tolist() == [0] and np.isfinite(ds.odometry.poses).all()


def test_import_rts_folder(store_dir, tmp_path):
    folder = tmp_path / "rts"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for k in range(3):
        pts = rng.uniform(-5000, 5000, size=(50, 3))
        flags = np.zeros(50, int)
        flags[:5] = 0x10  # invalid measurements
        rows = [f"{a:.1f} {b:.1f} {c:.1f} {f} 0 0" for (a, b, c), f in zip(pts, flags)]
        (folder / f"scan3d_0_{k}.3d").write_text("\n".join(rows) + "\n")
    odo = [f"{10 + k:.3f} {1000 * k:.1f} 0 0 0 0 0" for k in range(4)]
    (folder / "odometry_0_sync_interpol.dat").write_text("\n".join(odo) + "\n")
    info = run_json("import", "rts", folder, "--name", "rts1")
    assert info["n_scans"] == 3 and info["n_points"] == 3 * 45
    ds = Store().read_dataset("rts1")
    assert ds.scan_timestamps.tolist() == [10.0, 11.0, 12.0]
    assert len(ds.odometry) == 3 and ds.odometry.indices.tolist() == [0, 1, 2]
    assert np.abs(ds.scans.points).max() <= 5.0 * np.sqrt(3)  # millimetres became metres


def test_import_rosbag_matches_the_carmen_import(aces, tmp_path):
    store, _, _ = aces
    bag = real_file("ros/aces.sort.bag")
    root = tmp_path / "ds"
    info = run_json("import", "rosbag", bag, "--name", "bag", "--store", root, "--no-progress",
                    "--scan-topic", "/scan")  # decode only the scans (and /tf_static)
    assert info["n_scans"] == 7374 and info["extra"]["topics"]["scans"] == "/scan"
    t_bag = Store(root).read_dataset("bag", parts=[]).scan_timestamps
    t_log = store.read_dataset("aces", parts=[]).scan_timestamps
    np.testing.assert_allclose(t_bag, t_log, atol=1e-5)


# -- failures leave nothing behind ----------------------------------------------------------


def _leftovers(root):
    return sorted(os.listdir(root)) if os.path.isdir(root) else []


def test_malformed_log_fails_naming_the_line_and_leaves_nothing(store_dir, tmp_path):
    log = tmp_path / "bad.clf"
    log.write_text("ODOM 0 0 0 0 0 0 1.0 host 0\n"
                   "FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 1.1 host 0\n"
                   "FLASER 3 1.0 2.0 0 0 0 0 0 0 1.2 host 0\n")  # one reading short
    r = run("import", "carmen", log, "--name", "bad", ok=False)
    assert r.exit_code == 2 and "bad.clf:3" in r.stderr and r.stdout == ""
    assert _leftovers(store_dir / "datasets") == []


def test_failure_while_writing_leaves_no_dataset_and_no_temp_folder(store_dir, monkeypatch):
    real = np.save
    calls = {"n": 0}

    def save(*a, **kw):
        calls["n"] += 1
        if calls["n"] > 2:
            raise OSError("No space left on device")
        return real(*a, **kw)

    monkeypatch.setattr(np, "save", save)
    r = run("import", "uos", real_file("uos/scan000.3d").parent, "--name", "half", ok=False)
    assert calls["n"] == 3 and r.exit_code != 0
    assert _leftovers(store_dir / "datasets") == []


def test_bad_arguments(store_dir, tmp_path):
    osm = real_file("osm/hannover0.osm")
    r = run("import", "lidar", osm, "--name", "x", ok=False)
    assert r.exit_code == 2 and "unknown import format 'lidar'" in r.stderr
    r = run("import", "map", osm, "--name", "../evil", ok=False)
    assert r.exit_code == 2 and "invalid dataset name" in r.stderr
    r = run("import", "map", tmp_path / "missing.osm", "--name", "m", ok=False)
    assert r.exit_code == 2 and "missing.osm" in r.stderr
    run("import", "map", osm, "--name", "m")
    r = run("import", "map", osm, "--name", "m", ok=False)
    assert r.exit_code == 2 and "already exists" in r.stderr
    run("import", "map", osm, "--name", "m", "--overwrite", "--crs", "EPSG:25832")
    assert Store().read_manifest("m").crs == "EPSG:25832"
    r = run("export", "nope", tmp_path / "x.txt", "--what", "map", ok=False)
    assert r.exit_code == 2 and "no dataset 'nope'" in r.stderr
    r = run("export", "m", tmp_path / "x.txt", "--what", "scans", ok=False)
    assert r.exit_code == 2 and "has no scans" in r.stderr
    assert _leftovers(store_dir / "datasets") == ["m"]


def test_scan_folder_errors_name_the_file(store_dir, tmp_path):
    uos = tmp_path / "uos"
    uos.mkdir()
    for k in range(2):
        (uos / f"scan00{k}.3d").write_text("1 2 3\n4 5 6\n")
    (uos / "scan000.pose").write_text("0 0 0\n0 0 0\n")
    r = run("import", "uos", uos, "--name", "u", ok=False)
    assert r.exit_code == 2 and "scan001.pose" in r.stderr and "missing" in r.stderr
    (uos / "scan001.3d").write_text("1 2 3\n4 five 6\n")
    (uos / "scan001.pose").write_text("0 0 0\n0 0 0\n")
    r = run("import", "uos", uos, "--name", "u", ok=False)
    assert r.exit_code == 2 and "scan001.3d:2" in r.stderr
    r = run("import", "uos", tmp_path, "--name", "u", ok=False)
    assert r.exit_code == 2 and "no uos scanNNN.3d files" in r.stderr
    rts = tmp_path / "rts"
    rts.mkdir()
    (rts / "scan3d_0_0.3d").write_text("1 2 3 0 0 0\n")
    r = run("import", "rts", rts, "--name", "r", ok=False)
    assert r.exit_code == 2 and "odometry_0_sync_interpol.dat" in r.stderr
    (rts / "odometry_0_sync_interpol.dat").write_text("0 0 0 0 0 0 0\n")
    (rts / "scan3d_0_1.3d").write_text("1 2 3 0 0 0\n")
    r = run("import", "rts", rts, "--name", "r", ok=False)
    assert r.exit_code == 2 and "scan3d_0_1.3d needs line 2" in r.stderr
    assert _leftovers(store_dir / "datasets") == []


def test_import_warns_of_laser_records_stamped_before_their_predecessor(store_dir, tmp_path):
    log = tmp_path / "late.clf"
    log.write_text("ODOM 0 0 0 0 0 0 1.0 host 0\n"
                   "FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 1.2 host 0\n"
                   "FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 1.1 host 0\n")
    r = run("import", "carmen", log, "--name", "late", "--no-progress")
    assert "1 laser records are stamped earlier than the record before them (first at line 3)" in r.stderr
    assert "imported" in r.stderr
    ok = tmp_path / "ok.clf"
    ok.write_text("ODOM 0 0 0 0 0 0 1.0 host 0\nFLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 1.1 host 0\n")
    assert "warning" not in run("import", "carmen", ok, "--name", "ok", "--no-progress").stderr
