"""Malformed input through the two ways data enters: `refpath import` (the CLI, in
process) and the submission upload of the API (including hostile zips).

A failed import must exit non-zero with the broken file's name on stderr and leave the
store without the dataset (no partial folder); a successful one must leave a complete,
readable dataset. A failed upload must be a 4xx naming the file, with no submission row,
no trajectory row and no new file in the store.
"""

from __future__ import annotations

import io
import shutil
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
from server_fixtures import *
from server_fixtures import add_user, bearer, write_small_dataset
from typer.testing import CliRunner

from tests.conftest import require
from tests.unit.test_malformed_files import (
    TEXT_CASES,
    make_carmen,
    make_dxf,
    make_osm,
    make_rts_odometry,
    make_rts_scan,
    make_uos,
    make_uos_pose,
)

runner = CliRunner()

# The cases of the file corpus that go through the CLI as well (the corpus itself runs
# every case against every reader, in tests/unit/test_malformed_files.py).
CLI_CASES = ("empty", "truncated-half", "column-dropped", "nan", "absurd-1e300", "utf16", "latin1-bytes",
             "binary-garbage", "claims-1e12-points")


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")} if root.exists() else set()


# ---------------------------------------------------------------- sources to import


def _map_source(maker):
    def make(d: Path):
        p = maker(d)
        return ["map", str(p)], p

    return make


def _segments(d: Path) -> Path:
    from backend.formats.maps import write_map
    from tests.unit.test_malformed_files import _map

    return write_map(_map(), d / "map.txt", "segments")


def _geojson(d: Path) -> Path:
    from backend.formats.maps import write_map
    from tests.unit.test_malformed_files import _map

    return write_map(_map(), d / "map.geojson", "geojson")


def _csv_map(d: Path) -> Path:
    from backend.formats.maps import write_map
    from tests.unit.test_malformed_files import _map

    return write_map(_map(), d / "map.csv", "csv")


def carmen_source(d: Path):
    p = make_carmen(d)
    return ["carmen", str(p)], p


def uos_source(d: Path):
    """A uos folder of three scans; the case breaks the middle scan."""
    folder = d / "uos"
    folder.mkdir()
    for k in range(3):
        sub = d / f"s{k}"
        sub.mkdir()
        p = make_uos(sub)
        shutil.copyfile(p, folder / f"scan{k:03d}.3d")
        shutil.copyfile(make_uos_pose(sub), folder / f"scan{k:03d}.pose")
    return ["uos", str(folder)], folder / "scan001.3d"


def uos_pose_source(d: Path):
    args, _ = uos_source(d)
    return args, Path(args[1]) / "scan002.pose"


def rts_source(d: Path, broken: str = "scan"):
    folder = d / "rts"
    folder.mkdir()
    for k in range(3):
        sub = d / f"r{k}"
        sub.mkdir()
        shutil.copyfile(make_rts_scan(sub), folder / f"scan3d_0_{k}.3d")
    odo = make_rts_odometry(folder)
    return ["rts", str(folder)], (folder / "scan3d_0_1.3d" if broken == "scan" else odo)


def rts_odometry_source(d: Path):
    return rts_source(d, broken="odometry")


def uos_with_map_source(d: Path):
    """A valid uos folder with a broken --map."""
    args, _ = uos_source(d)
    m = make_osm(d)
    return args + ["--map", str(m)], m


SOURCES = {
    "carmen": carmen_source,
    "uos-scan": uos_source,
    "uos-pose": uos_pose_source,
    "rts-scan": rts_source,
    "rts-odometry": rts_odometry_source,
    "map-osm": _map_source(make_osm),
    "map-geojson": _map_source(_geojson),
    "map-dxf": _map_source(make_dxf),
    "map-segments": _map_source(_segments),
    "map-csv": _map_source(_csv_map),
    "uos-with-broken-map": uos_with_map_source,
}


def _import(store: Path, args: list[str], name: str = "broken"):
    from backend.cli import app

    return runner.invoke(app, ["import", *args, "--name", name, "--store", str(store), "--no-progress"])


def test_valid_sources_import(tmp_path):
    """The control: every source imports as it is (so the failures below are the damage's)."""
    from backend.store import Store

    for key, make in SOURCES.items():
        d = tmp_path / key
        d.mkdir()
        args, _ = make(d)
        r = _import(tmp_path / "store", args, name=key)
        assert r.exit_code == 0, f"{key}: {r.stderr}"
        Store(str(tmp_path / "store")).read_dataset(key)


@pytest.mark.parametrize("case", CLI_CASES)
@pytest.mark.parametrize("source", list(SOURCES))
def test_malformed_import_leaves_nothing(source, case, tmp_path):
    from backend.store import Store

    d = tmp_path / "src"
    d.mkdir()
    args, broken = SOURCES[source](d)
    data = broken.read_bytes()
    damaged = TEXT_CASES[case](data)
    if damaged == data:
        damaged = b"\x00garbage\xff" + data  # the case finds nothing to change (no header count): break it anyway
    broken.write_bytes(damaged)
    store = tmp_path / "store"
    store.mkdir()
    r = _import(store, args)
    assert r.exception is None or isinstance(r.exception, SystemExit), \
        f"{type(r.exception).__name__} escaped the CLI: {r.exception}"
    if r.exit_code == 0:
        # The damage left a readable file (a dropped optional column, an accepted value):
        # then the dataset must be whole and every number finite.
        ds = Store(str(store)).read_dataset("broken")
        for part in ("odometry", "truth"):
            t = getattr(ds, part)
            assert t is None or np.isfinite(t.poses).all()
        if ds.scans is not None:
            assert np.isfinite(ds.scans.points).all()
        if ds.map is not None:
            assert np.isfinite(ds.map.segments).all()
        assert case not in ("empty", "binary-garbage", "utf16"), f"{source}: {case} imported without an error"
        return
    stderr = r.stderr.replace("\n", "")
    assert r.exit_code == 2, f"exit {r.exit_code}: {stderr}"
    assert broken.name in stderr, f"stderr does not name {broken.name}: {stderr}"
    assert "Traceback" not in stderr
    assert _files(store) == set(), f"the failed import left {sorted(_files(store))}"


def test_failed_import_as_a_subprocess(tmp_path):
    """The installed command itself: exit code 2, the message on stderr, nothing stored."""
    import subprocess
    import sys

    d = tmp_path / "src"
    d.mkdir()
    args, broken = uos_source(d)
    broken.write_bytes(TEXT_CASES["nan"](broken.read_bytes()))
    store = tmp_path / "store"
    store.mkdir()
    refpath = Path(sys.executable).with_name("refpath")
    if not refpath.is_file():
        require(f"no installed refpath command beside {sys.executable} (make setup)")
    r = subprocess.run([str(refpath), "import", *args, "--name", "broken", "--store",
                        str(store), "--no-progress"], capture_output=True, text=True, timeout=120, check=False,
                       cwd=Path(__file__).resolve().parents[2])
    assert r.returncode == 2, r.stderr
    stderr = r.stderr.replace("\n", "")  # rich wraps long lines
    assert "scan001.3d" in stderr and "non-finite" in stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert _files(store) == set()


def test_rosbag_import_of_a_broken_bag(tmp_path):
    from tests.unit.test_formats_rosbag import _write_bag

    for case, damage in {"truncated": lambda b: b[: len(b) // 2], "garbage": lambda b: b"\x00" * 64 + b[64:],
                         "empty": lambda b: b""}.items():
        bag = _write_bag(tmp_path / f"{case}.bag", 1)
        bag.write_bytes(damage(bag.read_bytes()))
        store = tmp_path / f"store-{case}"
        store.mkdir()
        r = _import(store, ["rosbag", str(bag)])
        assert r.exit_code == 2, f"{case}: exit {r.exit_code} {r.stderr}"
        assert bag.name in r.stderr.replace("\n", ""), r.stderr
        assert _files(store) == set()


# ---------------------------------------------------------------- submission uploads


def _zip(members: dict[str, bytes], symlinks: dict[str, str] | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
        for name, target in (symlinks or {}).items():
            info = zipfile.ZipInfo(name)
            info.external_attr = (0o120777 << 16)  # S_IFLNK
            zf.writestr(info, target)
    return buf.getvalue()


def _declare_size(data: bytes, size: int) -> bytes:
    """The zip with every member's uncompressed size set to `size` in the local headers
    and the central directory (the bytes themselves unchanged)."""
    b = bytearray(data)
    for sig, off in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        i = b.find(sig)
        while i >= 0:
            b[i + off:i + off + 4] = struct.pack("<I", size)
            i = b.find(sig, i + 4)
    return bytes(b)


def _pose_text(k: int) -> bytes:
    return f"{100.0 * k:.1f} 0 {50.0 * k:.1f}\n0 {10.0 * k:.1f} 0\n".encode()


def _valid_pose_zip() -> dict[str, bytes]:
    return {f"scan{k:03d}.pose": _pose_text(k) for k in range(3)}


def _tum_text(n=20) -> bytes:
    return "".join(f"{2.0 * k:.1f} {k * 0.5:.3f} 0 0 0 0 0 1\n" for k in range(n)).encode()


ZIP_CASES = {
    # tiny zip whose directory declares 4 GB: refused before anything is unpacked
    "bomb-declared-4GB": lambda: _declare_size(_zip(_valid_pose_zip()), 0xFFFFFFF0),
    # a member declaring 100 bytes that inflates to 50 MB: never more than declared is read
    "bomb-lying-header": lambda: _declare_size(_zip({"scan000.pose": b"0" * (50 << 20)}), 100),
    "dot-dot-path": lambda: _zip({"../../etc/scan000.pose": _pose_text(0), **_valid_pose_zip()}),
    "absolute-path": lambda: _zip({"/tmp/scan009.pose": _pose_text(0), **_valid_pose_zip()}),
    "backslash-dot-dot": lambda: _zip({"..\\..\\scan009.pose": _pose_text(0), **_valid_pose_zip()}),
    "drive-letter": lambda: _zip({"C:/scan009.pose": _pose_text(0), **_valid_pose_zip()}),
    "symlink-member": lambda: _zip(_valid_pose_zip(), symlinks={"scan003.pose": "/etc/passwd"}),
    "nested-zip": lambda: _zip({"inner.zip": _zip(_valid_pose_zip())}),
    "duplicate-flattened-names": lambda: _zip({"a/scan000.pose": _pose_text(0), "b/scan000.pose": _pose_text(1)}),
    "encrypted-flag": lambda: _flag_encrypted(_zip(_valid_pose_zip())),
    "corrupt-deflate": lambda: _corrupt_data(_zip({"scan000.pose": _pose_text(0) * 200})),
    "truncated-zip": lambda: _zip(_valid_pose_zip())[:60],
    "empty-zip": lambda: _zip({}),
    "broken-pose-member": lambda: _zip({**_valid_pose_zip(), "scan001.pose": b"1 2 nan\n0 0 0\n"}),
}
# A truncation that cuts a number short ("0.41" -> "0.") cannot be told from a valid file
# (the corpus accepts it if all is finite); one that cuts fields off the last line can.
TEXT_UPLOADS = ("empty", "truncated-last-line", "column-dropped", "nan", "inf", "overflow-1e999", "utf16",
                "latin1-bytes", "nul-bytes", "binary-garbage", "line-of-10MB", "token-of-10MB", "not-a-number")


def _flag_encrypted(data: bytes) -> bytes:
    b = bytearray(data)
    for sig, off in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):
        i = b.find(sig)
        while i >= 0:
            b[i + off] |= 0x1
            i = b.find(sig, i + 4)
    return bytes(b)


def _corrupt_data(data: bytes) -> bytes:
    b = bytearray(data)
    start = 30 + len("scan000.pose")  # the member's compressed bytes follow its local header
    for i in range(start + 2, start + 12):
        b[i] ^= 0x5A
    return bytes(b)


def test_declared_zip_bomb_is_refused_before_unpacking(monkeypatch):
    """By its directory alone: not one member is opened."""
    from backend.api.submissions import upload

    # the second: honest members that add up beyond the (here 100 MB) limit
    bombs = [ZIP_CASES["bomb-declared-4GB"](), _zip({f"scan{k:03d}.pose": b" " * (10 << 20) for k in range(12)})]
    opened = []
    real_open = zipfile.ZipFile.open
    monkeypatch.setattr(zipfile.ZipFile, "open", lambda self, *a, **k: opened.append(a) or real_open(self, *a, **k))
    for bomb in bombs:
        with pytest.raises(ValueError, match="run.zip: zip unpacks to more than"):
            upload.read_upload(bomb, "run.zip", limit_bytes=100 << 20)
    assert opened == []


def test_lying_zip_member_is_not_inflated_beyond_its_declaration():
    """50 MB behind a 100-byte declaration: zipfile stops at the declared size and the
    CRC then fails; the upload is refused as unreadable."""
    from backend.api.submissions import upload

    with pytest.raises(ValueError, match="run.zip: not a readable zip file"):
        upload.read_upload(ZIP_CASES["bomb-lying-header"](), "run.zip")


@pytest.fixture(scope="module")
def upload_world(tmp_path_factory, sqlite_template):
    """One app for all upload cases (they must all leave it unchanged): SQLite, a dataset,
    a submitter's token."""
    from fastapi.testclient import TestClient

    from backend.api.app import ApiConfig, create_app
    from backend.db import dispose_engines
    from backend.settings import Settings

    root = tmp_path_factory.mktemp("uploads")
    (root / "data").mkdir()
    shutil.copyfile(sqlite_template, root / "refpath.db")
    settings = Settings(data_dir=root / "data", database_url=f"sqlite:///{root / 'refpath.db'}", secret_key="t")
    write_small_dataset(settings, "loop", 20)
    app = create_app(settings, ApiConfig(start_executor=False, frontend_dist=None, submission_quota=10**6))
    with TestClient(app) as client:
        token = add_user(settings, "submitter1", "submitter")
        yield client, bearer(token), settings
    dispose_engines()


def _rows(settings) -> tuple[int, int]:
    import sqlalchemy as sa

    from backend.db import create_engine, session_scope
    from backend.db.models import Submission, TrajectoryRow

    eng = create_engine(settings.effective_database_url)
    try:
        with session_scope(eng) as s:
            subs = s.scalar(sa.select(sa.func.count()).select_from(Submission))
            trajs = s.scalar(sa.select(sa.func.count()).select_from(TrajectoryRow)
                             .where(TrajectoryRow.kind == "submission"))
            return subs, trajs
    finally:
        eng.dispose()


def _upload_cases():
    for case in ZIP_CASES:
        yield pytest.param("zip", case, id=f"zip-{case}")
    for fmt in ("tum", "kitti", "csv"):
        for case in TEXT_UPLOADS:
            yield pytest.param(fmt, case, id=f"{fmt}-{case}")
    yield pytest.param("name", "dot-dot-filename", id="filename-dot-dot")
    yield pytest.param("name", "backslash-filename", id="filename-backslash")


def _cut_last_line(data: bytes) -> bytes:
    lines = data.rstrip().split(b"\n")
    sep = b"," if b"," in lines[-1] else b" "
    lines[-1] = lines[-1].rsplit(sep, 3)[0]
    return b"\n".join(lines)


def _text_upload(fmt: str, case: str) -> tuple[bytes, str]:
    import tempfile

    from backend.formats.trajectories import write_trajectory
    from tests.unit.test_malformed_files import _traj

    with tempfile.TemporaryDirectory() as d:
        p = write_trajectory(_traj(20), Path(d) / f"run.{fmt}", fmt)
        damage = _cut_last_line if case == "truncated-last-line" else TEXT_CASES[case]
        return damage(p.read_bytes()), f"run.{fmt}"


@pytest.mark.parametrize("kind,case", list(_upload_cases()))
def test_malformed_upload_leaves_nothing(upload_world, kind, case):
    client, sub, settings = upload_world
    if kind == "zip":
        data, name = ZIP_CASES[case](), "run.zip"
    elif kind == "name":
        data, name = b"garbage\x00\xff", ".." if case == "dot-dot-filename" else "..\\..\\x.tum"
    else:
        data, name = _text_upload(kind, case)
    before, rows = _files(Path(settings.data_dir)), _rows(settings)
    r = client.post("/api/datasets/loop/submissions", params={"method": "m", "filename": name}, content=data,
                    headers=sub)
    assert 400 <= r.status_code < 500, f"{r.status_code}: {r.text[:300]}"
    body = r.json()
    shown = Path(name.replace("\\", "/")).name or "upload.txt"
    assert shown in body["detail"] or name in body["detail"], body
    assert body.get("field") == "file" or r.status_code == 413, body
    assert _rows(settings) == rows, "a submission or trajectory row was left"
    assert _files(Path(settings.data_dir)) == before, "the failed upload left files in the store"


def test_valid_pose_zip_still_uploads(upload_world):
    """The control of the zip checks: a flat zip of .pose files (and folders in it) is accepted."""
    client, sub, settings = upload_world
    subs, trajs = _rows(settings)
    data = _zip({f"run/scan{k:03d}.pose": _pose_text(k) for k in range(3)})
    r = client.post("/api/datasets/loop/submissions", params={"method": "m", "filename": "run.zip"}, content=data,
                    headers=sub)
    assert r.status_code == 201, r.text
    assert r.json()["n_poses"] == 3 and _rows(settings) == (subs + 1, trajs + 1)
