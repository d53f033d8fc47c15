"""formats-B readers on the real files in ../shared/data."""

from __future__ import annotations

import numpy as np
import pytest

from backend.dataset import PAPER_CRS, PAPER_OFFSET
from backend.formats import maps
from backend.formats.carmen import carmen_to_dataset, read_carmen, read_relations
from backend.formats.crs import map_to_lonlat
from backend.formats.rosbag import bag_to_dataset, describe_bag, read_bag
from tests.conftest import real_file


@pytest.fixture(scope="module")
def aces_log():
    return read_carmen(real_file("radish/aces.clf.bz2"))


def test_hannover_osm_buildings_in_the_paper_frame():
    mf = maps.read_map(real_file("osm/hannover0.osm"))
    assert mf.source_format == "osm" and mf.crs == PAPER_CRS and mf.offset == PAPER_OFFSET
    assert mf.map.n_buildings == 39 and len(mf.map.segments) == 563
    # the campus lies within a few km of the paper's origin (52.3888 N, 9.7113 E)
    assert np.abs(mf.map.segments).max() < 3000
    lon, lat = map_to_lonlat(mf.map.segments[:, 0], mf.map.segments[:, 1]).T
    assert 52.380 < lat.min() and lat.max() < 52.388 and 9.711 < lon.min() and lon.max() < 9.722
    assert "Verfügungsgebäude" in mf.meta["names"]


def test_hannover_osm_into_utm(tmp_path):
    mf = maps.read_map(real_file("osm/hannover0.osm"), crs="EPSG:25832")
    gk = maps.read_map(real_file("osm/hannover0.osm"))
    assert mf.crs == "EPSG:25832" and mf.offset[0] % 100 == 0
    # same walls, same lengths in either projection (to a few cm over ~100 m walls)
    def lengths(m):
        s = m.map.segments
        return np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])
    assert np.allclose(lengths(mf), lengths(gk), rtol=2e-3)
    out = maps.write_map(gk, tmp_path / "h.geojson")
    assert maps.read_map(out).map.n_buildings == 39


def test_intel_log_counts():
    log = read_carmen(real_file("radish/intel.clf.bz2"))
    assert log.n_laser == 13631 and log.n_odometry == 26915
    assert set(log.laser_kinds) == {"FLASER"} and {len(r) for r in log.ranges} == {180}
    # a few records are out of time order in this log; the dataset is sorted
    ds = carmen_to_dataset(log, "intel")
    assert ds.manifest.n_scans == 13631 and np.all(np.diff(ds.scan_timestamps) >= 0)
    late = ds.manifest.provenance["out_of_order_records"]
    k = int(np.flatnonzero(log.lines == late["first_line"])[0])
    assert late["count"] == 631 and log.laser_timestamps[k] < log.laser_timestamps[k - 1]
    # recording order survives in scan_odometry: its stamps go back exactly where the file's do
    rec = ds.scan_odometry
    assert np.count_nonzero(np.diff(ds.scan_timestamps[rec.indices]) < 0) == 631
    np.testing.assert_array_equal(rec.poses[:, [0, 1, 5]], log.robot_poses)
    assert np.max([r.max() for r in log.ranges]) == pytest.approx(81.83, abs=0.01)


def test_aces_log_and_bag_agree(aces_log):
    log = aces_log
    assert log.n_laser == 7374 and log.n_odometry == 7375
    c = read_bag(real_file("ros/aces.sort.bag"), topics=["/scan", "/odom"])
    assert len(c.laser["/scan"]) == 7374 and len(c.odometry["/odom"]) == 7375
    # the bag was converted from the log: same stamps and ranges
    assert np.allclose(c.laser["/scan"].timestamps, log.laser_timestamps, atol=1e-5)
    assert np.allclose(c.laser["/scan"].ranges[100], log.ranges[100], atol=1e-4)
    assert np.allclose(c.odometry["/odom"].poses[:, [0, 1]], log.odom_poses[:, :2], atol=1e-5)
    ds_bag = bag_to_dataset(c, "aces-bag")
    ds_log = carmen_to_dataset(log, "aces-log")
    assert ds_bag.manifest.n_scans == ds_log.manifest.n_scans == 7374
    # Beam angles: the bag spreads 180 beams over 180 degrees (increment pi/179); CARMEN's
    # own reader uses 1 degree steps from -90 (the last beam of 181 dropped). Same ranges;
    # directions agree at the right end and drift apart to 1 degree at the left end.
    s = c.laser["/scan"]
    assert s.angles[0][0] == pytest.approx(log.angles[0][0], abs=1e-6)
    assert np.abs(s.angles[0] - log.angles[0]).max() == pytest.approx(np.radians(1.0), abs=1e-3)
    a, b = ds_bag.scans[100], ds_log.scans[100]
    assert a.shape == b.shape
    assert np.allclose(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1), atol=1e-4)


def test_aces_bag_counts_from_index():
    d = describe_bag(real_file("ros/aces.sort.bag"))
    assert d["counts"]["/scan"] == 7374 and d["counts"]["/odom"] == 7375 and d["ros_version"] == 1


def test_relations_files(aces_log):
    r = read_relations(real_file("radish/intel.relations"))
    with open(real_file("radish/intel.relations")) as f:
        lines = [ln for ln in f if ln.strip() and not ln.startswith("#")]
    assert len(r) == len(lines) == 2984
    assert len(read_relations(real_file("radish/aces.relations"))) == 1279
    # relation times are laser record times of the log
    log = aces_log
    a = read_relations(real_file("radish/aces.relations"))
    assert np.isin(np.round(a.t1, 6), np.round(log.laser_timestamps, 6)).mean() > 0.99
