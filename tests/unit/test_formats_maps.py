"""Reference map readers and writers on small hand-made files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.dataset import PAPER_CRS, PAPER_OFFSET, ReferenceMap
from backend.errors import FormatError
from backend.formats.crs import default_frame, ensure_proj_grids, lonlat_to_map, map_to_lonlat
from backend.formats.maps import read_map, write_map

SQUARE = np.array([[0, 0, 10, 0], [10, 0, 10, 5], [10, 5, 0, 5], [0, 5, 0, 0]], float)
TRI = np.array([[20, 0, 30, 0], [30, 0, 25, 8], [25, 8, 20, 0]], float)


def _seg_text(rows):
    return "".join(" ".join(f"{v:.4f}" for v in r) + "\n" for r in rows)


# ---------------------------------------------------------------- projections

def test_paper_offset_converts_to_hannover():
    lonlat = map_to_lonlat([0.0], [0.0], PAPER_CRS, PAPER_OFFSET)[0]
    assert lonlat[1] == pytest.approx(52.3888, abs=1e-4)
    assert lonlat[0] == pytest.approx(9.7113, abs=1e-4)
    back = lonlat_to_map([lonlat[0]], [lonlat[1]])[0]
    assert np.abs(back).max() < 1e-3


def test_beta2007_grid_is_found():
    # proj-data's BETA2007.gsb is installed on this machine type (make setup)
    assert ensure_proj_grids()


def test_default_frame_germany_and_elsewhere():
    assert default_frame(9.7, 52.4) == (PAPER_CRS, PAPER_OFFSET)
    crs, off = default_frame(-97.74, 30.28)  # Austin, Texas: UTM 14N
    assert crs == "EPSG:32614"
    assert off[0] % 100 == 0 and off[1] % 100 == 0
    assert 5e5 < off[0] + 1e5 and 3.3e6 < off[1] < 3.4e6
    assert default_frame(151.2, -33.9)[0] == "EPSG:32756"  # Sydney, southern hemisphere
    assert default_frame(9.7, 52.4, crs="EPSG:25832")[0] == "EPSG:25832"


# ---------------------------------------------------------------- segment text

def test_segments_text_groups_buildings_by_connectivity(tmp_path):
    p = tmp_path / "map.txt"
    p.write_text("# walls\n" + _seg_text(SQUARE) + "\n" + _seg_text(TRI))
    mf = read_map(p)
    assert mf.source_format == "segments" and mf.crs == PAPER_CRS and mf.offset == PAPER_OFFSET
    assert np.allclose(mf.map.segments, np.vstack([SQUARE, TRI]))
    assert mf.map.building_ids.tolist() == [0] * 4 + [1] * 3
    assert mf.map.n_buildings == 2


def test_segments_text_with_building_column(tmp_path):
    p = tmp_path / "map.txt"
    p.write_text(_seg_text(np.hstack([SQUARE, [[7], [7], [3], [3]]])))
    mf = read_map(p)
    assert mf.map.building_ids.tolist() == [0, 0, 1, 1]


def test_segments_absolute_coordinates_get_the_offset_subtracted(tmp_path):
    p = tmp_path / "abs.txt"
    p.write_text(_seg_text(SQUARE + np.array(PAPER_OFFSET * 2)))
    mf = read_map(p)
    assert np.allclose(mf.map.segments, SQUARE)
    assert mf.meta["coordinates"] == "absolute"


@pytest.mark.parametrize("line,needle", [
    ("1 2 3\n", "found 3"),
    ("1 2 3 x\n", "'x'"),
    ("1 2 nan 4\n", "non-finite"),
    ("1 2 inf 4\n", "non-finite"),
    ("1 2 3 4 5 6\n", "found 6"),
])
def test_segments_text_bad_line_is_named(tmp_path, line, needle):
    p = tmp_path / "bad.txt"
    p.write_text(_seg_text(SQUARE[:2]) + line)
    with pytest.raises(FormatError) as e:
        read_map(p, fmt="segments")
    assert e.value.line == 3 and f"{p}:3" in str(e.value) and needle in str(e.value)


def test_segments_empty_file(tmp_path):
    p = tmp_path / "empty.txt"
    p.write_text("# nothing\n\n")
    with pytest.raises(FormatError, match="empty"):
        read_map(p, fmt="segments")


# ---------------------------------------------------------------- CSV

def test_csv_with_header_and_building(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("x1,y1,x2,y2,building\n" + "".join(f"{a},{b},{c},{d},{i}\n"
                                                    for (a, b, c, d), i in zip(TRI, [4, 4, 9])))
    mf = read_map(p)
    assert mf.source_format == "csv"
    assert mf.map.building_ids.tolist() == [0, 0, 1]


@pytest.mark.parametrize("row,needle", [("1,2,3\n", "found 3"), ("1,2,a,4,0\n", "'a'"), ("1,2,3,NaN,0\n", "non-finite")])
def test_csv_bad_row_is_named(tmp_path, row, needle):
    p = tmp_path / "m.csv"
    p.write_text("x1,y1,x2,y2,building\n0,0,1,1,0\n" + row)
    with pytest.raises(FormatError) as e:
        read_map(p)
    assert e.value.line == 3 and needle in str(e.value)


def test_csv_wrong_header(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("a,b,c,d\n0,0,1,1\n")
    with pytest.raises(FormatError) as e:
        read_map(p, fmt="csv")
    assert e.value.line == 1


# ---------------------------------------------------------------- writers round trip

@pytest.mark.parametrize("name", ["m.geojson", "m.csv", "m.txt"])
def test_writers_round_trip(tmp_path, name):
    m = ReferenceMap(np.vstack([SQUARE, TRI]) + [100, -200, 100, -200], np.array([0] * 4 + [1] * 3, np.int32),
                     np.array([12.0, np.nan]))
    out = write_map(m, tmp_path / name)
    back = read_map(out)
    assert back.crs == PAPER_CRS and back.offset == PAPER_OFFSET
    assert np.allclose(back.map.segments, m.segments, atol=1e-4)
    assert back.map.building_ids.tolist() == m.building_ids.tolist()
    if name.endswith(".geojson"):
        assert back.map.building_heights[0] == 12.0 and np.isnan(back.map.building_heights[1])
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_geojson_round_trip_keeps_a_non_paper_frame(tmp_path):
    m = ReferenceMap(SQUARE.copy(), np.zeros(4, np.int32))
    out = write_map(m, tmp_path / "m.geojson", crs="EPSG:32614", offset=(620000.0, 3350000.0))
    back = read_map(out)
    assert back.crs == "EPSG:32614" and back.offset == (620000.0, 3350000.0)
    assert np.allclose(back.map.segments, SQUARE, atol=1e-4)


# ---------------------------------------------------------------- GeoJSON

def _feature(geom, **props):
    return {"type": "Feature", "properties": props, "geometry": geom}


def test_geojson_polygon_multipolygon_linestring(tmp_path):
    ring = [[9.71, 52.38], [9.711, 52.38], [9.711, 52.381], [9.71, 52.381], [9.71, 52.38]]
    hole = [[9.7103, 52.3803], [9.7106, 52.3803], [9.7106, 52.3806], [9.7103, 52.3803]]
    doc = {"type": "FeatureCollection", "features": [
        _feature({"type": "Polygon", "coordinates": [ring, hole]}, name="A", height=20),
        _feature({"type": "MultiPolygon", "coordinates": [[ring], [ring]]}),
        _feature({"type": "LineString", "coordinates": ring[:3]}),
        _feature({"type": "Point", "coordinates": [9.7, 52.3]}),
    ]}
    p = tmp_path / "b.geojson"
    p.write_text(json.dumps(doc))
    mf = read_map(p)
    assert mf.crs == PAPER_CRS and mf.meta["source_crs"] == "EPSG:4326"
    assert len(mf.map.segments) == 4 + 3 + 8 + 2
    assert mf.map.n_buildings == 3
    assert mf.map.building_heights[0] == 20 and np.isnan(mf.map.building_heights[1])
    # ~70 m x 110 m box
    s = mf.map.segments[:4]
    assert 60 < np.abs(s[0, 2] - s[0, 0]) < 80


def test_geojson_crs_member_projected(tmp_path):
    coords = (SQUARE[:, :2] + PAPER_OFFSET).tolist()
    doc = {"type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::31467"}},
           "features": [_feature({"type": "LineString", "coordinates": coords + [coords[0]]})]}
    p = tmp_path / "gk.geojson"
    p.write_text(json.dumps(doc))
    mf = read_map(p)
    assert mf.crs == PAPER_CRS
    assert np.allclose(mf.map.segments, SQUARE, atol=1e-6)


def test_geojson_syntax_error_names_line(tmp_path):
    p = tmp_path / "bad.geojson"
    p.write_text('{\n "type": "FeatureCollection",\n "features": [\n  {"type": "Feature",, }\n ]\n}\n')
    with pytest.raises(FormatError) as e:
        read_map(p)
    assert e.value.line == 4


@pytest.mark.parametrize("coords,needle", [([[9.7, "a"], [9.8, 52.0]], "not numbers"),
                                           ([[9.7, 52.0]], "at least 2"),
                                           ([[9.7, float("nan")], [9.8, 52.0]], "non-finite")])
def test_geojson_bad_coordinates_name_the_feature(tmp_path, coords, needle):
    doc = {"type": "FeatureCollection", "features": [
        _feature({"type": "LineString", "coordinates": [[9.7, 52.0], [9.71, 52.0]]}),
        _feature({"type": "LineString", "coordinates": coords})]}
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps(doc))
    with pytest.raises(FormatError) as e:
        read_map(p)
    assert "features[1]" in str(e.value) and needle in str(e.value)


def test_geojson_empty(tmp_path):
    p = tmp_path / "e.geojson"
    p.write_text("")
    with pytest.raises(FormatError, match="empty"):
        read_map(p)


# ---------------------------------------------------------------- OSM

OSM = """<?xml version='1.0' encoding='UTF-8'?>
<osm version='0.6'>
  <node id='1' lat='52.3800' lon='9.7100' />
  <node id='2' lat='52.3800' lon='9.7110' />
  <node id='3' lat='52.3810' lon='9.7110' />
  <node id='4' lat='52.3810' lon='9.7100' />
  <node id='5' lat='52.3802' lon='9.7102' />
  <node id='6' lat='52.3802' lon='9.7104' />
  <node id='7' lat='52.3804' lon='9.7104' />
  <node id='8' lat='52.3820' lon='9.7120' />
  <node id='9' lat='52.3820' lon='9.7125' />
  <node id='10' lat='52.3825' lon='9.7125' />
  <way id='100'>
    <nd ref='8' /><nd ref='9' /><nd ref='10' /><nd ref='8' />
    <tag k='building' v='yes' /><tag k='building:levels' v='4' /><tag k='name' v='Tower' />
  </way>
  <way id='101'><nd ref='1' /><nd ref='2' /><nd ref='3' /></way>
  <way id='102'><nd ref='3' /><nd ref='4' /><nd ref='1' /></way>
  <way id='103'><nd ref='5' /><nd ref='6' /><nd ref='7' /><nd ref='5' /></way>
  <way id='104'><nd ref='1' /><nd ref='3' /><tag k='highway' v='footway' /></way>
  <way id='105'><nd ref='1' /><nd ref='99' /><nd ref='2' /><nd ref='1' /><tag k='building' v='yes' /></way>
  <way id='106'><nd ref='8' /><nd ref='9' /><nd ref='10' /><nd ref='8' /><tag k='building' v='no' /></way>
  <relation id='200'>
    <member type='way' ref='101' role='outer' /><member type='way' ref='102' role='outer' />
    <member type='way' ref='103' role='inner' />
    <tag k='type' v='multipolygon' /><tag k='building' v='university' /><tag k='height' v='18.5 m' />
  </relation>
</osm>
"""


def test_osm_ways_and_multipolygon_relations(tmp_path):
    p = tmp_path / "campus.osm"
    p.write_text(OSM)
    mf = read_map(p)
    assert mf.source_format == "osm" and mf.crs == PAPER_CRS
    # way 100: triangle (3); relation 200: outer 2+2 + inner 3; way 105 skipped (missing node 99)
    assert mf.map.n_buildings == 2
    assert len(mf.map.segments) == 3 + 7
    assert mf.map.building_heights.tolist() == [12.0, 18.5]  # 4 levels x 3 m; height tag
    assert mf.meta["names"][0] == "Tower"
    assert any("105" in s and "missing" in s for s in mf.meta["skipped"])
    # within a few km of the paper's origin
    assert np.abs(mf.map.segments).max() < 3000


def test_osm_bad_xml_names_line(tmp_path):
    p = tmp_path / "bad.osm"
    p.write_text(OSM.replace("<way id='103'>", "<way id='103'"))
    with pytest.raises(FormatError) as e:
        read_map(p)
    assert e.value.line is not None and e.value.line == OSM.splitlines().index(
        next(line for line in OSM.splitlines() if "way id='103'" in line)) + 1


def test_osm_bad_coordinate_names_line(tmp_path):
    p = tmp_path / "bad.osm"
    p.write_text(OSM.replace("lat='52.3802' lon='9.7104'", "lat='north' lon='9.7104'"))
    with pytest.raises(FormatError) as e:
        read_map(p)
    expected = next(i for i, ln in enumerate(OSM.splitlines(), 1) if "node id='6'" in ln)
    assert e.value.line == expected and "north" in str(e.value)


def test_osm_without_buildings(tmp_path):
    p = tmp_path / "nob.osm"
    p.write_text("<osm version='0.6'>\n<node id='1' lat='52' lon='9' />\n</osm>\n")
    with pytest.raises(FormatError, match="no buildings"):
        read_map(p)


def test_osm_truncated(tmp_path):
    p = tmp_path / "t.osm"
    p.write_text(OSM[: len(OSM) // 2])
    with pytest.raises(FormatError) as e:
        read_map(p)
    assert e.value.line is not None


# ---------------------------------------------------------------- DXF

def test_dxf_lines_and_lwpolylines(tmp_path):
    import ezdxf

    doc = ezdxf.new()
    msp = doc.modelspace()
    msp.add_lwpolyline([(0, 0), (10, 0), (10, 5), (0, 5)], close=True)
    for a, b, c, d in TRI:
        msp.add_line((a, b), (c, d))
    msp.add_circle((50, 50), 3)  # ignored
    p = tmp_path / "m.dxf"
    doc.saveas(p)
    mf = read_map(p)
    assert mf.source_format == "dxf" and mf.map.n_buildings == 2
    assert np.allclose(mf.map.segments[:4], SQUARE)
    assert np.allclose(mf.map.segments[4:], TRI)


def _dxf_text(tmp_path):
    import ezdxf

    doc = ezdxf.new()
    doc.modelspace().add_line((0, 0), (1, 1))
    doc.saveas(tmp_path / "ok.dxf")
    return (tmp_path / "ok.dxf").read_text().splitlines()


def test_dxf_non_numeric_coordinate_names_line(tmp_path):
    lines = _dxf_text(tmp_path)
    k = max(i for i in range(0, len(lines) - 1, 2) if lines[i].strip() == "10")  # the LINE's start x
    for bad, needle in (("abc", "needs a number"), ("nan", "non-finite")):
        broken = lines[: k + 1] + [bad] + lines[k + 2:]
        p = tmp_path / "bad.dxf"
        p.write_text("\n".join(broken) + "\n")
        with pytest.raises(FormatError) as e:
            read_map(p)
        assert e.value.line == k + 2 and needle in str(e.value)


def test_dxf_truncated_and_empty(tmp_path):
    lines = _dxf_text(tmp_path)
    p = tmp_path / "cut.dxf"
    p.write_text("\n".join(lines[: (len(lines) // 4) * 2]) + "\n")  # an even number of lines, half the file
    with pytest.raises(FormatError, match="truncated|EOF") as e:
        read_map(p)
    assert e.value.line is not None
    p.write_text("")
    with pytest.raises(FormatError, match="empty"):
        read_map(p)


def test_geographic_target_crs_is_refused(tmp_path):
    p = tmp_path / "m.txt"
    p.write_text(_seg_text(SQUARE))
    with pytest.raises(ValueError, match="projected"):
        read_map(p, crs="EPSG:4326")
    with pytest.raises(FormatError, match="unknown CRS"):
        read_map(p, crs="EPSG:999999")


def test_unknown_extension(tmp_path):
    p = tmp_path / "m.xyz"
    p.write_text("1 2 3\n")
    with pytest.raises(FormatError, match="not a map file"):
        read_map(p)
