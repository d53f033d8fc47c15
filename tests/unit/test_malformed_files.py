"""A corpus of malformed files for every reader, generated here from valid ones.

Every format starts from a valid file written by refpath's own writer (or by hand where
there is none); each case breaks it one way: truncated, a column dropped or added,
NaN/inf, absurd values, wrong encoding, binary garbage, empty, a 10 MB line, a header
that claims 10^12 points. A reader must then either give an error of refpath's own
(FormatError/ValueError) whose message names the file — never an IndexError,
UnicodeDecodeError, struct.error, MemoryError or the like — or, where the damage leaves
a readable file, data that is all finite.
"""

from __future__ import annotations

import re
import shutil
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from backend.errors import RefpathError

HUGE_LINE = 10 * 1024 * 1024
MAX_COORDINATE_M = 1e9  # what the readers call absurd (Earth's radius is 6.4e6 m)


# ---------------------------------------------------------------- valid samples


def _traj(n=8):
    from backend.algorithms.trajectory import Trajectory

    t = np.arange(n) * 0.5 + 100.0
    poses = np.zeros((n, 6))
    poses[:, 0] = np.linspace(0, 7, n)
    poses[:, 1] = np.sin(np.arange(n))
    poses[:, 5] = np.linspace(0, 1, n)
    return Trajectory(t, poses, indices=np.arange(n), name="t")


def _points(n=12):
    rng = np.random.default_rng(0)
    return rng.uniform(-5, 5, (n, 3)), rng.uniform(0, 1, n)


def _map():
    from backend.dataset import ReferenceMap

    seg = np.array([[0.0, 0, 10, 0], [10, 0, 10, 10], [10, 10, 0, 10], [0, 10, 0, 0], [20, 0, 25, 0], [25, 0, 25, 5]])
    return ReferenceMap(seg, np.array([0, 0, 0, 0, 1, 1], np.int32))


def make_uos(d: Path) -> Path:
    from backend.formats.pointclouds import write_uos

    pts, inten = _points()
    return write_uos(d / "scan000.3d", pts, intensity=inten, pose=np.array([1.0, 2, 0, 0, 0, 0.3]))


def make_uos_pose(d: Path) -> Path:
    from backend.formats.pointclouds import write_uos_pose

    return write_uos_pose(d / "scan000.pose", np.array([1.0, 2, 0.5, 0.1, 0, 0.3]))


def make_rts_scan(d: Path) -> Path:
    rows = [f"{1000 + 10 * k} {200 * k} {-50 * k} {16 if k == 3 else 0} 0 0" for k in range(10)]
    p = d / "scan3d_0_0.3d"
    p.write_text("\n".join(rows) + "\n")
    return p


def make_rts_odometry(d: Path) -> Path:
    rows = [f"{1.5 * k:.3f} {100.0 * k:.1f} {20.0 * k:.1f} 0.0 0.0 {0.01 * k:.3f} 0.0" for k in range(8)]
    p = d / "odometry_0_sync_interpol.dat"
    p.write_text("\n".join(rows) + "\n")
    return p


def _cloud_maker(ext: str, **kw):
    def make(d: Path) -> Path:
        from backend.formats.pointclouds import write_pointcloud

        pts, inten = _points()
        return write_pointcloud(d / f"cloud.{ext}", pts, intensity=inten, **kw)

    return make


def make_ply_ascii(d: Path) -> Path:
    pts, _ = _points()
    p = d / "cloud.ply"
    head = f"ply\nformat ascii 1.0\nelement vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    p.write_text(head + "".join(f"{a:.4f} {b:.4f} {c:.4f}\n" for a, b, c in pts))
    return p


def make_pcd_ascii(d: Path) -> Path:
    pts, _ = _points()
    p = d / "cloud.pcd"
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA ascii\n")
    p.write_text(head + "".join(f"{a:.4f} {b:.4f} {c:.4f}\n" for a, b, c in pts))
    return p


def _traj_maker(fmt: str, name: str):
    def make(d: Path) -> Path:
        from backend.formats.trajectories import write_trajectory

        return write_trajectory(_traj(), d / name, fmt)

    return make


def _map_maker(fmt: str, name: str):
    def make(d: Path) -> Path:
        from backend.formats.maps import write_map

        return write_map(_map(), d / name, fmt)

    return make


def make_osm(d: Path) -> Path:
    nodes = [(1, 52.3800, 9.7100), (2, 52.3800, 9.7110), (3, 52.3806, 9.7110), (4, 52.3806, 9.7100)]
    text = "<?xml version='1.0' encoding='UTF-8'?>\n<osm version='0.6'>\n"
    text += "".join(f"  <node id='{i}' lat='{la:.7f}' lon='{lo:.7f}'/>\n" for i, la, lo in nodes)
    text += ("  <way id='10'>\n" + "".join(f"    <nd ref='{i}'/>\n" for i in (1, 2, 3, 4, 1))
             + "    <tag k='building' v='yes'/>\n    <tag k='height' v='12'/>\n  </way>\n</osm>\n")
    p = d / "map.osm"
    p.write_text(text)
    return p


def make_dxf(d: Path) -> Path:
    body = ""
    for x1, y1, x2, y2 in _map().segments:
        body += f"0\nLINE\n8\nbuildings\n10\n{x1:.3f}\n20\n{y1:.3f}\n30\n0.0\n11\n{x2:.3f}\n21\n{y2:.3f}\n31\n0.0\n"
    p = d / "map.dxf"
    p.write_text(f"0\nSECTION\n2\nENTITIES\n{body}0\nENDSEC\n0\nEOF\n")
    return p


def make_carmen(d: Path) -> Path:
    lines = ["# CARMEN Logfile", "PARAM robot_frontlaser_offset 0.0 nohost 0"]
    for k in range(6):
        t = 1.0 + k * 0.1
        lines.append(f"ODOM {0.1 * k:.2f} 0.0 {0.01 * k:.3f} 0.1 0.0 0.0 {t:.6f} host {t:.6f}")
        r = " ".join(f"{1.0 + 0.5 * j:.2f}" for j in range(5))
        lines.append(f"FLASER 5 {r} {0.1 * k:.2f} 0.0 0.0 {0.1 * k:.2f} 0.0 0.0 {t + 0.05:.6f} host {t + 0.05:.6f}")
    p = d / "log.clf"
    p.write_text("\n".join(lines) + "\n")
    return p


def make_relations(d: Path) -> Path:
    p = d / "log.relations"
    p.write_text("".join(f"{1.05 + 0.1 * k:.6f} {1.15 + 0.1 * k:.6f} 0.1 0.0 0 0 0 0.01\n" for k in range(5)))
    return p


def make_nmea(d: Path) -> Path:
    from backend.formats.nmea import write_nmea

    k = 6
    ll = np.stack([52.38 + 1e-5 * np.arange(k), 9.71 + 1e-5 * np.arange(k)], axis=1)
    return write_nmea(d / "gps.nmea", 1.6e9 + np.arange(k), ll)


def make_gps_csv(d: Path) -> Path:
    from backend.formats.nmea import read_nmea, write_gps_csv

    return write_gps_csv(d / "gps.csv", read_nmea(make_nmea(d)))


def make_pose_folder(d: Path) -> Path:
    from backend.formats.trajectories import write_pose_folder

    return write_pose_folder(_traj(4), d / "poses")


def make_frames_folder(d: Path) -> Path:
    from backend.formats.trajectories import write_frames_folder

    return write_frames_folder(_traj(4), d / "frames")


# ---------------------------------------------------------------- readers and their outputs


def _finite_cloud(c):
    return [c.points] + ([c.intensity] if c.intensity is not None else []) + ([c.pose] if c.pose is not None else [])


def _cloud_positions(c):
    return [c.absolute_points()]


def _traj_positions(t):
    return [t.poses[:, :3]]


def _map_positions(mf):
    return [mf.map.segments]


def _finite_traj(t):
    return [t.timestamps, t.poses]


def _finite_map(mf):
    m = mf.map
    return [m.segments] + ([m.building_heights] if m.building_heights is not None else [])


def _finite_fixes(f):
    ok = np.isfinite(f.latlon).all(axis=1)
    return [f.timestamps, f.latlon[ok]]


def _read(fn_path: str, **kw):
    module, name = fn_path.rsplit(".", 1)

    def read(path):
        import importlib

        return getattr(importlib.import_module(f"backend.formats.{module}"), name)(path, **kw)

    return read


@dataclass
class Fmt:
    make: Callable[[Path], Path]
    read: Callable
    finite: Callable  # the reader's output -> arrays that must be all finite
    kind: str = "text"  # text | binary
    member: str | None = None  # folders: the file inside that the cases break
    counts: bool = False  # its header gives a point/element count
    positions: Callable | None = None  # the output -> coordinates in metres (none beyond ±1e9 m)


FORMATS: dict[str, Fmt] = {
    "uos.3d": Fmt(make_uos, _read("pointclouds.read_uos"), _finite_cloud, positions=_cloud_positions),
    "uos.pose": Fmt(make_uos_pose, _read("pointclouds.read_uos_pose"), lambda p: [p]),
    "rts.3d": Fmt(make_rts_scan, _read("pointclouds.read_rts_scan"), _finite_cloud, positions=_cloud_positions),
    "rts.odometry": Fmt(make_rts_odometry, _read("pointclouds.read_rts_odometry"), _finite_traj,
                         positions=_traj_positions),
    "xyz": Fmt(_cloud_maker("xyz"), _read("pointclouds.read_xyz"), _finite_cloud, positions=_cloud_positions),
    "ply-ascii": Fmt(make_ply_ascii, _read("pointclouds.read_ply"), _finite_cloud, counts=True, positions=_cloud_positions),
    "ply-binary": Fmt(_cloud_maker("ply"), _read("pointclouds.read_ply"), _finite_cloud, kind="binary", counts=True, positions=_cloud_positions),
    "pcd-ascii": Fmt(make_pcd_ascii, _read("pointclouds.read_pcd"), _finite_cloud, counts=True, positions=_cloud_positions),
    "pcd-binary": Fmt(_cloud_maker("pcd"), _read("pointclouds.read_pcd"), _finite_cloud, kind="binary", counts=True, positions=_cloud_positions),
    "las": Fmt(_cloud_maker("las"), _read("pointclouds.read_las"), _finite_cloud, kind="binary", positions=_cloud_positions),
    "tum": Fmt(_traj_maker("tum", "t.tum"), _read("trajectories.read_tum"), _finite_traj, positions=_traj_positions),
    "kitti": Fmt(_traj_maker("kitti", "t.kitti"), _read("trajectories.read_kitti"), _finite_traj, positions=_traj_positions),
    "csv-trajectory": Fmt(_traj_maker("csv", "t.csv"), _read("trajectories.read_csv_trajectory"), _finite_traj, positions=_traj_positions),
    "pose-folder": Fmt(make_pose_folder, _read("trajectories.read_pose_folder"), _finite_traj, positions=_traj_positions,
                       member="scan001.pose"),
    "frames-folder": Fmt(make_frames_folder, _read("trajectories.read_frames_folder"), _finite_traj, positions=_traj_positions,
                         member="scan001.frames"),
    "osm": Fmt(make_osm, _read("maps.read_map"), _finite_map, positions=_map_positions),
    "geojson": Fmt(_map_maker("geojson", "map.geojson"), _read("maps.read_map"), _finite_map, positions=_map_positions),
    "dxf": Fmt(make_dxf, _read("maps.read_map"), _finite_map, positions=_map_positions),
    "segments": Fmt(_map_maker("segments", "map.txt"), _read("maps.read_map"), _finite_map, positions=_map_positions),
    "csv-map": Fmt(_map_maker("csv", "map.csv"), _read("maps.read_map", fmt="csv"), _finite_map, positions=_map_positions),
    "carmen": Fmt(make_carmen, _read("carmen.read_carmen"),
                  lambda log: [log.odom_timestamps, log.odom_poses, log.laser_timestamps, log.laser_poses], counts=True),
    "relations": Fmt(make_relations, _read("carmen.read_relations"), lambda r: [r.t1, r.t2, r.rel]),
    "nmea": Fmt(make_nmea, _read("nmea.read_nmea"), _finite_fixes),
    "gps-csv": Fmt(make_gps_csv, _read("nmea.read_gps_csv"), _finite_fixes),
}


# ---------------------------------------------------------------- the damage

_NUMBER = re.compile(rb"(?<![\w.])-?\d+\.\d+(?:[eE][-+]?\d+)?(?![\w.])")
_INT = re.compile(rb"(?<![\w.\-])\d+(?![\w.])")


def _data_lines(data: bytes) -> list[int]:
    """Indices of the lines with at least two numbers (the data, not headers)."""
    lines = data.split(b"\n")
    count = [len(_NUMBER.findall(ln)) + len(_INT.findall(ln)) for ln in lines]
    need = 2 if max(count, default=0) >= 2 else 1  # DXF, indented GeoJSON: one number a line
    return [i for i, c in enumerate(count) if c >= need]


def _edit_line(data: bytes, edit: Callable[[bytes], bytes], which: float = 0.6) -> bytes:
    lines = data.split(b"\n")
    idx = _data_lines(data)
    if not idx:
        return data
    i = idx[min(int(len(idx) * which), len(idx) - 1)]
    lines[i] = edit(lines[i])
    return b"\n".join(lines)


def _sub_number(value: bytes, which: float = 0.6):
    def edit(data: bytes) -> bytes:
        def one(line: bytes) -> bytes:
            m = _NUMBER.search(line) or _INT.search(line)
            return line if m is None else line[:m.start()] + value + line[m.end():]

        return _edit_line(data, one, which)

    return edit


def _drop_token(line: bytes) -> bytes:
    parts = re.split(rb"([ ,\t]+)", line.rstrip())
    return b"".join(parts[:-2]) if len(parts) > 2 else b""


def _add_token(line: bytes) -> bytes:
    sep = b"," if b"," in line and b" " not in line.strip() else b" "
    return line.rstrip() + sep + b"1.5"


def _claim_huge_count(data: bytes) -> bytes:
    """The header's point/element count (PLY, PCD, uos 'W x H', CARMEN FLASER N) -> 10^12."""
    for pat in (rb"(element vertex )\d+", rb"(POINTS )\d+", rb"(WIDTH )\d+", rb"^(\d+ x )\d+", rb"(FLASER )\d+"):
        data = re.sub(pat, rb"\g<1>1000000000000", data, count=1, flags=re.MULTILINE)
    return data


def _claim_negative_count(data: bytes) -> bytes:
    for pat in (rb"(element vertex )\d+", rb"(POINTS )\d+", rb"(WIDTH )\d+", rb"(FLASER )\d+"):
        data = re.sub(pat, rb"\g<1>-5", data, count=1)
    return data


def _las_huge(data: bytes) -> bytes:
    b = bytearray(data)
    b[107:111] = struct.pack("<I", 0xFFFFFFFF)  # legacy point count
    if len(b) >= 255 and b[25] >= 4:  # LAS 1.4: the 64-bit count
        b[247:255] = struct.pack("<Q", 10**12)
    return bytes(b)


def _garbage(n=4096):
    return lambda data: np.random.default_rng(7).integers(0, 256, n, dtype=np.uint8).tobytes()


def _flip_middle(data: bytes) -> bytes:
    b = bytearray(data)
    rng = np.random.default_rng(3)
    for i in rng.integers(len(b) // 3, len(b), 16):
        b[i] = (b[i] + 97) % 256
    return bytes(b)


TEXT_CASES: dict[str, Callable[[bytes], bytes]] = {
    "empty": lambda d: b"",
    "only-whitespace": lambda d: b"\n \n\t\n",
    "truncated-half": lambda d: d[: len(d) // 2],
    "truncated-mid-number": lambda d: d.rstrip()[:-3],
    "column-dropped": lambda d: _edit_line(d, _drop_token),
    "column-added": lambda d: _edit_line(d, _add_token),
    "nan": _sub_number(b"nan"),
    "inf": _sub_number(b"inf"),
    "minus-inf": _sub_number(b"-inf"),
    "overflow-1e999": _sub_number(b"1e999"),
    "absurd-1e300": _sub_number(b"1e300"),
    "absurd-1e300-first-line": _sub_number(b"1e300", which=0.0),
    "negative-count": _claim_negative_count,
    "claims-1e12-points": _claim_huge_count,
    "not-a-number": _sub_number(b"1.2.3"),
    "utf16": lambda d: d.decode("latin-1").encode("utf-16"),
    "latin1-bytes": lambda d: _edit_line(d, lambda ln: ln + b" \xe9\xff\xfe"),
    "nul-bytes": lambda d: _edit_line(d, lambda ln: ln[:3] + b"\x00\x00" + ln[3:]),
    "binary-garbage": _garbage(),
    "line-of-10MB": lambda d: d + b"1.0 " * (HUGE_LINE // 4) + b"\n",
    "token-of-10MB": lambda d: _edit_line(d, lambda ln: b"9" * HUGE_LINE + b" " + ln),
}

BINARY_CASES: dict[str, Callable[[bytes], bytes]] = {
    "empty": lambda d: b"",
    "truncated-header": lambda d: d[:40],
    "truncated-half": lambda d: d[: len(d) // 2],
    "truncated-last-byte": lambda d: d[:-1],
    "flipped-bytes": _flip_middle,
    "binary-garbage": _garbage(),
    "claims-1e12-points": _claim_huge_count,
    "negative-count": _claim_negative_count,
    "utf16-header": lambda d: d[:200].decode("latin-1").encode("utf-16") + d[200:],
    "trailing-10MB": lambda d: d + b"\x00" * HUGE_LINE,
}


COUNT_CASES = ("negative-count", "claims-1e12-points")

def _billion_laughs(_data: bytes) -> bytes:
    ents = [b"<!ENTITY l0 'lol'>"] + [b"<!ENTITY l%d '%s'>" % (k, b"".join([b"&l%d;" % (k - 1)] * 10))
                                      for k in range(1, 10)]
    return (b"<?xml version='1.0'?>\n<!DOCTYPE osm [\n" + b"\n".join(ents) + b"\n]>\n"
            b"<osm version='0.6'><node id='1' lat='52.38' lon='9.71'><tag k='n' v='&l9;'/></node></osm>\n")


def _sub_field(k: int, value: bytes):
    """Field k (0-based) of a data line -> value (the generic cases hit the first number,
    which is a timestamp in TUM and CSV)."""
    def edit(data: bytes) -> bytes:
        def one(line: bytes) -> bytes:
            sep = b"," if b"," in line else None
            parts = line.split(sep) if sep else line.split()
            parts[k] = value
            return (sep or b" ").join(parts)

        return _edit_line(data, one)

    return edit


# Format-specific structure damage (beyond what the generic cases reach).
SPECIAL_CASES: dict[tuple[str, str], Callable[[bytes], bytes]] = {
    ("geojson", "nested-100000-deep"):
        lambda d: b'{"type": "FeatureCollection", "features": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",
    ("geojson", "ragged-coordinates"):
        lambda d: b'{"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", '
                  b'"coordinates": [[[0, 0], [1], [1, 1, 1], [0, 0]]]}}',
    ("geojson", "features-not-objects"): lambda d: b'{"type": "FeatureCollection", "features": [1, "x", null]}',
    ("geojson", "geometry-a-string"):
        lambda d: b'{"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": "abc"}]}',
    ("geojson", "bad-refpath-offset"):
        lambda d: d.replace(b'"type"', b'"refpath": {"crs": "EPSG:31467", "offset": ["a", null]}, "type"', 1),
    ("geojson", "coordinates-strings"):
        lambda d: b'{"type": "Feature", "properties": {}, "geometry": {"type": "LineString", '
                  b'"coordinates": [["a", "b"], ["c", "d"]]}}',
    ("tum", "position-1e300"): _sub_field(1, b"1e300"),
    ("kitti", "translation-1e300"): _sub_field(3, b"1e300"),
    ("csv-trajectory", "position-1e300"): _sub_field(2, b"1e300"),
    ("frames-folder", "translation-1e300"): _sub_field(12, b"1e300"),
    ("rts.odometry", "position-1e300"): _sub_field(1, b"1e300"),
    ("osm", "billion-laughs"): _billion_laughs,
    ("osm", "way-refers-to-missing-node"): lambda d: d.replace(b"<nd ref='3'/>", b"<nd ref='999'/>"),
    ("osm", "unclosed-tag"): lambda d: d.replace(b"</way>", b""),
    ("osm", "lat-out-of-range"): lambda d: d.replace(b"lat='52.3800000'", b"lat='952.38'", 1),
    ("dxf", "odd-line-count"): lambda d: d.rstrip(b"\n").rsplit(b"\n", 1)[0] + b"\n10\n",
    ("dxf", "group-code-not-a-number"): lambda d: d.replace(b"\n10\n", b"\nxx\n", 1),
    ("carmen", "flaser-count-beyond-line"): lambda d: d.replace(b"FLASER 5 ", b"FLASER 500 ", 1),
    ("carmen", "odom-missing-fields"): lambda d: d.replace(b"ODOM 0.00 0.0 0.000", b"ODOM 0.00", 1),
    ("nmea", "bad-checksum"): lambda d: re.sub(rb"\*[0-9A-F]{2}", b"*00", d, count=1),
    ("nmea", "lat-minutes-60"): lambda d: re.sub(rb"(\$GPGGA,[^,]*,\d\d)\d\d", rb"\g<1>75", d, count=1),
}


def _cases():
    for fmt, spec in FORMATS.items():
        table = BINARY_CASES if spec.kind == "binary" else TEXT_CASES
        for case in table:
            if case in COUNT_CASES and not spec.counts:
                continue
            yield pytest.param(fmt, case, id=f"{fmt}-{case}")
    yield pytest.param("las", "las-header-claims-1e12-points", id="las-header-claims-1e12-points")
    for fmt, case in SPECIAL_CASES:
        yield pytest.param(fmt, case, id=f"{fmt}-{case}")


CASES = list(_cases())


def _damage(fmt: str, case: str, data: bytes) -> bytes:
    if case == "las-header-claims-1e12-points":
        return _las_huge(data)
    if (fmt, case) in SPECIAL_CASES:
        return SPECIAL_CASES[fmt, case](data)
    return (BINARY_CASES if FORMATS[fmt].kind == "binary" else TEXT_CASES)[case](data)


# Exceptions that are refpath's way of saying "bad input", and the ones that are not
# (their own subclasses of ValueError included).
NOT_CLEAR = (UnicodeError, IndexError, KeyError, struct.error, MemoryError, OverflowError, ZeroDivisionError,
             TypeError, AttributeError, AssertionError, RecursionError)


def check_reader(spec: Fmt, target: Path, named: Path):
    """Read `target`; an error must be clear and name `named`, a result must be finite."""
    try:
        out = spec.read(target)
    except NOT_CLEAR as e:
        raise AssertionError(f"{type(e).__name__} instead of a clear error: {e}") from e
    except (RefpathError, ValueError) as e:
        assert named.name in str(e), f"error does not name the file {named.name}: {e}"
        return e
    for a in spec.finite(out):
        a = np.asarray(a, float)
        assert np.isfinite(a).all(), f"read without error but gave non-finite values: {a[~np.isfinite(a)][:5]}"
    for a in spec.positions(out) if spec.positions else []:
        a = np.asarray(a, float)
        assert not (np.abs(a) > MAX_COORDINATE_M).any(), f"read without error an absurd coordinate {np.abs(a).max():g}"
    return None


@pytest.fixture(scope="module")
def valid_samples(tmp_path_factory):
    """Each format's valid file (or folder), written once; checked to read back."""
    root = tmp_path_factory.mktemp("valid")
    out = {}
    for fmt, spec in FORMATS.items():
        d = root / fmt
        d.mkdir()
        path = spec.make(d)
        spec.read(path)  # the corpus starts from files the readers accept
        out[fmt] = path
    return out


@pytest.mark.parametrize("fmt,case", CASES)
def test_malformed_file_gives_a_clear_error(fmt, case, valid_samples, tmp_path):
    spec = FORMATS[fmt]
    src = valid_samples[fmt]
    if spec.member:  # a folder format: one file inside it is broken
        target = tmp_path / src.name
        shutil.copytree(src, target)
        broken = target / spec.member
    else:
        target = broken = tmp_path / src.name
        shutil.copyfile(src, target)
        if src.with_suffix(".pose").is_file() and fmt == "uos.3d":
            shutil.copyfile(src.with_suffix(".pose"), target.with_suffix(".pose"))
    data = broken.read_bytes()
    damaged = _damage(fmt, case, data)
    assert damaged != data, f"the case {case} left the {fmt} file as it was"
    broken.write_bytes(damaged)
    check_reader(spec, target, broken)


# ---------------------------------------------------------------- ROS bags

BAG_CASES: dict[str, Callable[[bytes], bytes]] = {
    "empty": lambda d: b"",
    "truncated-header": lambda d: d[:13],
    "truncated-half": lambda d: d[: len(d) // 2],
    "truncated-last-bytes": lambda d: d[:-5],
    "flipped-bytes": _flip_middle,
    "binary-garbage": _garbage(),
    "trailing-10MB": lambda d: d + b"\xff" * HUGE_LINE,
}
ROS2_META_CASES: dict[str, Callable[[bytes], bytes]] = {
    "metadata-empty": lambda d: b"",
    "metadata-garbage": _garbage(512),
    "metadata-not-yaml": lambda d: b"rosbag2_bagfile_information: [unclosed\n",
    "metadata-utf16": lambda d: d.decode("utf-8").encode("utf-16"),
    "metadata-counts-negative": lambda d: re.sub(rb"message_count: \d+", b"message_count: -5", d),
    "metadata-counts-1e12": lambda d: re.sub(rb"message_count: \d+", b"message_count: 1000000000000", d),
}


def _bag_cases():
    for variant in ("ros1", "ros2", "ros2-mcap"):
        for case in BAG_CASES:
            yield pytest.param(variant, case, id=f"{variant}-{case}")
        if variant != "ros1":
            for case in ROS2_META_CASES:
                yield pytest.param(variant, case, id=f"{variant}-{case}")


@pytest.fixture(scope="module")
def valid_bags(tmp_path_factory):
    from tests.unit.test_formats_rosbag import _write_bag

    root = tmp_path_factory.mktemp("bags")
    return {"ros1": _write_bag(root / "valid.bag", 1), "ros2": _write_bag(root / "valid_ros2", 2),
            "ros2-mcap": _write_bag(root / "valid_mcap", 2, mcap=True)}


@pytest.mark.parametrize("variant,case", list(_bag_cases()))
def test_malformed_bag_gives_a_clear_error(variant, case, valid_bags, tmp_path):
    from backend.formats.rosbag import describe_bag, read_bag

    src = valid_bags[variant]
    if src.is_dir():
        target = tmp_path / src.name
        shutil.copytree(src, target)
        if case.startswith("metadata"):
            broken = target / "metadata.yaml"
            table = ROS2_META_CASES
        else:
            broken = next(p for p in target.iterdir() if p.suffix in (".db3", ".mcap"))
            table = BAG_CASES
    else:
        target = broken = tmp_path / src.name
        shutil.copyfile(src, target)
        table = BAG_CASES
    data = broken.read_bytes()
    damaged = table[case](data)
    assert damaged != data
    broken.write_bytes(damaged)

    def read(path):
        describe_bag(path)
        return read_bag(path)

    def finite(contents):
        return [t.poses for t in (getattr(contents, "odometry", None) or {}).values()] if isinstance(
            getattr(contents, "odometry", None), dict) else []

    check_reader(Fmt(lambda d: d, read, finite), target, broken if broken.parent != target else target)
