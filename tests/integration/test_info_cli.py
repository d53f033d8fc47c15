"""`refpath info PATH [--json]` and detect.describe on real and hand-made files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.cli import app
from backend.describe import describe
from backend.errors import FormatError
from tests.conftest import real_file

runner = CliRunner()


def _info(path) -> dict:
    r = runner.invoke(app, ["info", str(path), "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_info_uos_scan():
    d = _info(real_file("uos/scan000.3d"))
    assert d["format"] == "uos" and d["n_points"] == 81360


def test_info_osm():
    d = _info(real_file("osm/hannover0.osm"))
    assert d["format"] == "osm" and d["n_buildings"] == 39 and d["n_segments"] == 563
    assert d["crs"] == "EPSG:31467" and d["offset"] == [3548500.0, 5806400.0]
    assert max(abs(v) for v in d["extent"]["min"] + d["extent"]["max"]) < 3000


def test_info_carmen_log():
    d = _info(real_file("radish/aces.clf.bz2"))
    assert d["format"] == "carmen" and d["n_laser"] == 7374 and d["n_odometry"] == 7375
    assert d["points_per_scan"] == 180


def test_info_ros_bag():
    d = _info(real_file("ros/aces.sort.bag"))
    assert d["format"] == "rosbag1" and d["n_laser"] == 7374 and d["n_odometry"] == 7375
    assert d["topics"]["/scan"]["type"] == "sensor_msgs/msg/LaserScan"


def test_info_tum_and_relations():
    d = _info(real_file("trajectories/freiburg1_xyz-groundtruth.txt"))
    assert d["format"] == "tum" and d["n_poses"] > 0
    d = _info(real_file("radish/intel.relations"))
    assert d["format"] == "relations" and d["n_relations"] == 2984


def test_info_human_output():
    r = runner.invoke(app, ["info", str(real_file("osm/hannover0.osm"))])
    assert r.exit_code == 0 and "n_buildings" in r.stdout and "39" in r.stdout


def test_info_bad_file_names_the_line(tmp_path):
    p = tmp_path / "walls.txt"
    p.write_text("0 0 1 1\n1 1 2 x\n")
    r = runner.invoke(app, ["info", str(p), "--json"])
    assert r.exit_code == 2
    assert "{" not in r.stdout  # no JSON for a failure
    flat = "".join(r.output.split())  # rich wraps long lines
    assert f"{p}:2" in flat and "'x'" in flat


def test_info_missing_and_unknown(tmp_path):
    r = runner.invoke(app, ["info", str(tmp_path / "nothing.osm"), "--json"])
    assert r.exit_code == 2
    p = tmp_path / "what.bin"
    p.write_bytes(b"\x00\x01\x02")
    r = runner.invoke(app, ["info", str(p)])
    # rich wraps the message at 80 columns, and where depends on the length of tmp_path
    assert r.exit_code == 2 and "not a file format" in " ".join(r.output.split())


# ---------------------------------------------------------------- describe on hand-made inputs

def test_describe_segments_csv_nmea_gps_csv(tmp_path):
    (tmp_path / "m.txt").write_text("0 0 1 0\n1 0 1 1\n5 5 6 6\n")
    d = describe(tmp_path / "m.txt")
    assert d["format"] == "segments" and d["n_segments"] == 3 and d["n_buildings"] == 2
    (tmp_path / "m.csv").write_text("x1,y1,x2,y2\n0,0,1,0\n")
    assert describe(tmp_path / "m.csv")["format"] == "csv"
    from backend.formats.nmea import write_nmea

    write_nmea(tmp_path / "g.nmea", [1e9, 1e9 + 1], [[52.0, 9.0], [52.0, 9.1]])
    d = describe(tmp_path / "g.nmea")
    assert d["format"] == "nmea" and d["n_fixes"] == 2 and d["n_valid"] == 2
    (tmp_path / "g.csv").write_text("timestamp,lat,lon\n1,52,9\n")
    assert describe(tmp_path / "g.csv")["format"] == "gps-csv"


def test_describe_uos_folder_with_poses(tmp_path):
    for i in range(2):
        (tmp_path / f"scan{i:03d}.3d").write_text("".join(f"{k} {k + 1} {k + 2}\n" for k in range(5 + i)))
        (tmp_path / f"scan{i:03d}.pose").write_text("0 0 0\n0 0 0\n")
    d = describe(tmp_path)
    assert d["format"] == "uos-folder" and d["n_scans"] == 2 and d["points_per_scan"] == [5, 6]
    assert d["n_points"] == 11 and d["n_poses"] == 2


def test_describe_carmen_by_content(tmp_path):
    p = tmp_path / "robot.log"
    p.write_text("ODOM 0 0 0 0 0 0 1.0 host 1.0\nFLASER 2 1.0 2.0 0 0 0 0 0 0 1.1 host 1.1\n")
    d = describe(p)
    assert d["format"] == "carmen" and d["n_laser"] == 1 and d["n_odometry"] == 1


def test_describe_dataset_folder(tmp_path):
    from backend.dataset import Dataset, Manifest, ReferenceMap, Scans
    from backend.store import Store

    seg = np.array([[0, 0, 1, 0], [1, 0, 1, 1], [5, 5, 6, 6]], float)
    ds = Dataset(Manifest("tiny", 2, sensors=["scans", "map"]), np.array([0.0, 1.0]),
                 scans=Scans.from_list([np.zeros((3, 3), np.float32), np.ones((4, 3), np.float32)]),
                 map=ReferenceMap(seg, np.array([0, 0, 1], np.int32)))
    store = Store(tmp_path / "store")
    store.write_dataset(ds)
    d = describe(tmp_path / "store" / "tiny")
    assert d["format"] == "refpath-dataset" and d["n_scans"] == 2 and d["n_points"] == 7
    assert d["n_segments"] == 3 and d["n_buildings"] == 2


def test_describe_empty_folder(tmp_path):
    with pytest.raises(FormatError, match="no supported data"):
        describe(tmp_path)


def test_describe_rts_folder(tmp_path):
    for i in range(3):
        # mm, type flag 0x10 = invalid
        (tmp_path / f"scan3d_0_{i}.3d").write_text("1000 2000 3000 0 0 0\n1500 0 0 16 0 0\n" + "10 20 30 0 0 0\n" * i)
    (tmp_path / "odometry_0_sync_interpol.dat").write_text("".join(f"{i} 0 0 0 0 0 0\n" for i in range(3)))
    d = describe(tmp_path)
    assert d["format"] == "rts-folder" and d["n_scans"] == 3
    assert d["points_per_scan"] == [1, 2, 3] and d["n_points"] == 6 and d["n_odometry"] == 3


def test_info_store_dataset_by_name(store_dir):
    from backend.dataset import Dataset, Manifest, Scans
    from backend.store import open_store

    ds = Dataset(Manifest("named", 1, sensors=["scans"]), np.array([0.0]),
                 scans=Scans.from_list([np.zeros((5, 3), np.float32)]))
    open_store().write_dataset(ds)
    d = _info("named")
    assert d["format"] == "refpath-dataset" and d["name"] == "named" and d["n_points"] == 5
    r = runner.invoke(app, ["info", "no-such-name", "--json"])
    assert r.exit_code == 2


def test_describe_plain_folder_lists_known_files(tmp_path):
    (tmp_path / "walls.txt").write_text("0 0 1 0\n")
    (tmp_path / "log.clf").write_text("ODOM 0 0 0 0 0 0 1.0 host 1.0\n")
    (tmp_path / "notes.md").write_text("# hello\n")
    d = describe(tmp_path)
    assert d["format"] == "folder" and d["files"] == {"log.clf": "carmen", "walls.txt": "segments"}
