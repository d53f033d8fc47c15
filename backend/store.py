"""The dataset store: datasets and per-run artifacts as folders of `.npy` arrays.

Layout of one dataset (folder `<root>/<name>/`, or the same under an fsspec URL)::

    manifest.json                  Manifest (name, crs, offset, n_scans, sensors, provenance, ...)
    scan_timestamps.npy            (n,) float64
    scans/points.npy               (M, 3) float32, all scans concatenated (memory-mapped on load)
    scans/offsets.npy              (n+1,) int64: scan i is points[offsets[i]:offsets[i+1]]
    scans/classes.npy              (M,) uint8        optional
    scans/intensity.npy            (M,) float32      optional
    odometry/ odometry_gyro/ truth/   timestamps.npy (K,) float64, poses.npy (K, 6) float64,
                                      indices.npy (K,) int64 optional, meta.json (name, meta)
    scan_odometry/                 the same, one pose per scan in recording order (indices required)
    imu/                           timestamps.npy, angular_velocity.npy (K, 3)
    gps/                           timestamps, xy, latlon, altitude, quality (int8), hdop
    map/                           segments.npy (S, 4) float64, building_ids.npy (S,) int32,
                                   building_heights.npy (B,) float64 optional
    artifacts/<kind>/<run_id>/     run results: `.npy` arrays + meta.json

Every write goes to a hidden temporary sibling folder, is fsynced, and is then renamed
into place, so a reader never sees half a dataset and a failed write leaves nothing.
Loading checks every file's shape, dtype and finiteness against the manifest and names
the offending file in the DatasetError.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import shutil
import socket
import struct
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .algorithms.trajectory import Trajectory
from .dataset import FORMAT_VERSION, Dataset, GpsFixes, Imu, Manifest, ReferenceMap, Scans
from .errors import DatasetError

MANIFEST = "manifest.json"
ARTIFACTS = "artifacts"
_TMP_PREFIX = ".tmp-"
_OLD_PREFIX = ".old-"
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+@=-]{0,127}$")
_TRAJECTORY_PARTS = ("odometry", "odometry_gyro", "truth", "scan_odometry")


def validate_name(name: str, what: str = "dataset name") -> str:
    """A name that is safe as one path component: letters, digits and `_ . + @ = -`."""
    if not isinstance(name, str) or not _NAME_RE.match(name) or ".." in name:
        raise DatasetError(
            f"invalid {what} {name!r}: use 1-128 letters, digits and _ . + @ = - "
            "(no '/', no '..', not starting with '.' or '-')")
    return name


# ---------------------------------------------------------------------------------------
# File systems: plain os for local folders (fast, fsync, mmap), fsspec for anything else.


class _LocalFS:
    local = True

    def __init__(self, durable: bool = True):
        self.durable = durable  # fsync files and folders before the rename (off: tests, scratch stores)

    def join(self, *parts: str) -> str:
        return os.path.join(*parts)

    def parent(self, p: str) -> str:
        return os.path.dirname(p.rstrip("/")) or "."

    def basename(self, p: str) -> str:
        return os.path.basename(p.rstrip("/"))

    def exists(self, p: str) -> bool:
        return os.path.exists(p)

    def isdir(self, p: str) -> bool:
        return os.path.isdir(p)

    def isfile(self, p: str) -> bool:
        return os.path.isfile(p)

    def listdir(self, p: str) -> list[str]:
        return sorted(os.listdir(p)) if os.path.isdir(p) else []

    def makedirs(self, p: str) -> None:
        os.makedirs(p, exist_ok=True)

    def open(self, p: str, mode: str):
        return open(p, mode)

    def size(self, p: str) -> int:
        return os.path.getsize(p)

    def sync_file(self, f) -> None:
        f.flush()
        if self.durable:
            os.fsync(f.fileno())

    def sync_dir(self, p: str) -> None:
        if not self.durable:
            return
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def rename(self, src: str, dst: str) -> None:
        os.rename(src, dst)  # atomic on POSIX; fails if dst is a non-empty folder

    def replace_file(self, src: str, dst: str) -> None:
        os.replace(src, dst)  # atomic on POSIX

    def exchange(self, a: str, b: str) -> bool:
        """Swap two folders in one atomic step (Linux renameat2 RENAME_EXCHANGE), so that
        an overwrite never has a moment without the dataset. False where unsupported."""
        return _rename_exchange(a, b)

    def rmtree(self, p: str) -> None:
        shutil.rmtree(p, ignore_errors=True)

    def load_npy(self, p: str, h: NpyHeader, mmap: bool):
        order = "F" if h.fortran_order else "C"
        if mmap:
            return np.memmap(p, dtype=h.dtype, mode="r", offset=h.data_offset, shape=h.shape, order=order)
        with open(p, "rb") as f:
            f.seek(h.data_offset)
            a = np.fromfile(f, dtype=h.dtype, count=h.count)
        return _shaped(a, h, p)


def _rename_exchange(a: str, b: str) -> bool:
    import ctypes
    import errno
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # glibc < 2.28
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.EXDEV):
        return False  # kernel or file system without it: the caller falls back to two renames
    raise OSError(err, os.strerror(err), a)


class _FsspecFS:
    local = False

    def __init__(self, fs):
        self.fs = fs

    def join(self, *parts: str) -> str:
        return "/".join([parts[0].rstrip("/")] + [q.strip("/") for q in parts[1:]])

    def parent(self, p: str) -> str:
        return p.rstrip("/").rsplit("/", 1)[0]

    def basename(self, p: str) -> str:
        return p.rstrip("/").rsplit("/", 1)[-1]

    def exists(self, p: str) -> bool:
        return self.fs.exists(p)

    def isdir(self, p: str) -> bool:
        return self.fs.isdir(p)

    def isfile(self, p: str) -> bool:
        return self.fs.isfile(p)

    def listdir(self, p: str) -> list[str]:
        if not self.fs.isdir(p):
            return []
        return sorted(self.basename(e) for e in self.fs.ls(p, detail=False))

    def makedirs(self, p: str) -> None:
        self.fs.makedirs(p, exist_ok=True)

    def open(self, p: str, mode: str):
        return self.fs.open(p, mode)

    def size(self, p: str) -> int:
        return int(self.fs.size(p))

    def sync_file(self, f) -> None:
        f.flush()

    def sync_dir(self, p: str) -> None:
        pass

    def rename(self, src: str, dst: str) -> None:
        if self.fs.exists(dst):
            raise FileExistsError(dst)
        self.fs.mv(src, dst, recursive=True)

    def replace_file(self, src: str, dst: str) -> None:
        self.fs.mv(src, dst)  # object stores replace a key in one put

    def exchange(self, a: str, b: str) -> bool:
        return False

    def rmtree(self, p: str) -> None:
        if self.fs.exists(p):
            self.fs.rm(p, recursive=True)

    def load_npy(self, p: str, h: NpyHeader, mmap: bool):
        with self.fs.open(p, "rb") as f:
            f.seek(h.data_offset)
            data = f.read(h.count * h.dtype.itemsize)
        return _shaped(np.frombuffer(data, dtype=h.dtype).copy(), h, p)


def _durable_default() -> bool:
    return os.environ.get("REFPATH_STORE_FSYNC", "1").strip().lower() not in ("0", "false", "no", "off")


def _filesystem(root, durable: bool | None = None) -> tuple[object, str]:
    """(fs, root path) for a folder path, a `file://` URL or any fsspec URL."""
    s = os.fspath(root)
    durable = _durable_default() if durable is None else durable
    if "://" not in s:
        return _LocalFS(durable), os.path.abspath(s)
    import fsspec
    from fsspec.implementations.local import LocalFileSystem

    fs, path = fsspec.core.url_to_fs(s)
    if isinstance(fs, LocalFileSystem):
        return _LocalFS(durable), os.path.abspath(path)
    return _FsspecFS(fs), path.rstrip("/") or "/"


# ---------------------------------------------------------------------------------------
# Atomic folder writes.

# Temporary folders carry their writer (pid and host), so the leftovers of a writer that
# died (a killed worker) can be swept while other writers are busy.
_WRITER_RE = re.compile(r"-w(\d+)@([^/@]+)$")


def _writer_tag() -> str:
    return f"-w{os.getpid()}@{socket.gethostname()}"


def _writer_dead(name: str) -> bool:
    """True only for a temporary folder of a process of this host that no longer runs."""
    m = _WRITER_RE.search(name)
    if m is None or m.group(2) != socket.gethostname():
        return False
    try:
        os.kill(int(m.group(1)), 0)
    except ProcessLookupError:
        return True
    except OSError:  # e.g. EPERM: it exists
        return False
    return False


class _FolderWriter:
    """Collects files in a temporary folder; `commit()` renames it into place."""

    def __init__(self, fs, target: str):
        self.fs = fs
        self.target = target
        parent = fs.parent(target)
        fs.makedirs(parent)
        self.tmp = fs.join(parent, f"{_TMP_PREFIX}{fs.basename(target)}-{uuid.uuid4().hex[:12]}{_writer_tag()}")
        fs.makedirs(self.tmp)
        self._dirs = {self.tmp}

    def _path(self, rel: str) -> str:
        p = self.fs.join(self.tmp, *rel.split("/"))
        d = self.fs.parent(p)
        if d not in self._dirs:
            self.fs.makedirs(d)
            self._dirs.add(d)
        return p

    def array(self, rel: str, a: np.ndarray) -> None:
        with self.fs.open(self._path(rel), "wb") as f:
            np.save(f, np.asarray(a), allow_pickle=False)
            self.fs.sync_file(f)

    def json(self, rel: str, obj, what: str) -> None:
        try:
            text = json.dumps(obj, indent=2, default=_json_default, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{what}: not JSON serialisable: {e}") from None
        with self.fs.open(self._path(rel), "wb") as f:
            f.write((text + "\n").encode())
            self.fs.sync_file(f)

    def commit(self, overwrite: bool) -> str:
        fs = self.fs
        if fs.local:
            for d in sorted(self._dirs, key=len, reverse=True):
                fs.sync_dir(d)
        old = None
        if fs.exists(self.target):
            if not overwrite:
                raise DatasetError(f"{self.target}: already exists (use overwrite)")
            if fs.exchange(self.tmp, self.target):
                # the new version is in place; the old one now sits in the temp folder
                if fs.local:
                    fs.sync_dir(fs.parent(self.target))
                fs.rmtree(self.tmp)
                return self.target
            old = fs.join(fs.parent(self.target),
                          f"{_OLD_PREFIX}{fs.basename(self.target)}-{uuid.uuid4().hex[:12]}{_writer_tag()}")
            fs.rename(self.target, old)
        try:
            fs.rename(self.tmp, self.target)
        except BaseException as e:
            if old is not None:
                fs.rename(old, self.target)  # put the previous version back
            elif isinstance(e, OSError) and fs.exists(self.target):
                raise DatasetError(f"{self.target}: already exists (written by someone else meanwhile)") from None
            raise
        if fs.local:
            fs.sync_dir(fs.parent(self.target))
        if old is not None:
            fs.rmtree(old)
        return self.target

    def abort(self) -> None:
        self.fs.rmtree(self.tmp)


def _atomic_folder(fs, target: str, fill, overwrite: bool) -> str:
    w = None
    try:
        w = _FolderWriter(fs, target)
        fill(w)
        return w.commit(overwrite)
    except OSError as e:
        if _disk_full(e):
            # Name the disk, not the numpy internals: the user has to free space there.
            why = e.strerror if e.errno else str(e)
            raise DatasetError(f"{target}: not written, the disk is full ({why};{_free_space(fs, target)}); "
                               "nothing of it was kept") from None
        raise
    finally:
        if w is not None:
            w.abort()  # no-op after a successful commit (the temp folder is gone)


_NUMPY_SHORT_WRITE = re.compile(r"not enough free space|\d+ requested and \d+ written", re.IGNORECASE)


def _disk_full(e: OSError) -> bool:
    # numpy reports ENOSPC as a bare OSError, without errno: "Not enough free space to
    # write N bytes ..." (its preallocation) or "N requested and M written" (a short write).
    return e.errno in (errno.ENOSPC, errno.EDQUOT) or bool(_NUMPY_SHORT_WRITE.search(str(e)))


def _free_space(fs, target: str) -> str:
    if not fs.local:
        return ""
    p = fs.parent(target)
    while p and not os.path.isdir(p):
        p = os.path.dirname(p)
    try:
        st = os.statvfs(p)
    except OSError:
        return ""
    free_mb, size_mb = st.f_bavail * st.f_frsize / 1e6, st.f_blocks * st.f_frsize / 1e6
    return f" {free_mb:.1f} MB free of {size_mb:.1f} MB on the file system of {p}"


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


# ---------------------------------------------------------------------------------------
# File-level checks while reading.


@dataclass
class _Spec:
    rel: str  # path inside the dataset folder
    dtype: np.dtype
    shape: tuple  # ints, or None for "any"
    finite: bool = True
    mmap: bool = False


# The .npy header is read here and not by numpy: numpy parses it with ast.literal_eval, and
# CPython 3.11's AST builder keeps its recursion counter per interpreter, not per thread, so
# two request threads parsing at once (a GC finaliser switching threads mid-parse) fail with
# "SystemError: AST constructor recursion depth mismatch". The header is a fixed-format dict
# literal; a strict parser of it needs no ast and no lock.

_NPY_MAGIC = b"\x93NUMPY"
_NPY_HEADER_MAX = 65536  # bytes; numpy writes < 200 for any array we store
_NPY_LENGTH = {1: ("<H", "latin1"), 2: ("<I", "latin1"), 3: ("<I", "utf8")}
_NPY_ENTRY = re.compile(r"""\s*(?P<q>['"])(?P<key>\w+)(?P=q)\s*:\s*(?:
      (?P<sq>['"])(?P<descr>[^'"\\]*)(?P=sq)      # 'descr': '<f8'
    | (?P<bool>True|False)                        # 'fortran_order': False
    | \((?P<shape>[^()]*)\)                        # 'shape': (5, 6)
    )\s*(?P<comma>,?)""", re.VERBOSE)
_NPY_INT = re.compile(r"\s*(\d+)\s*")


@dataclass(frozen=True)
class NpyHeader:
    shape: tuple[int, ...]
    fortran_order: bool
    dtype: np.dtype
    data_offset: int  # bytes before the data

    @property
    def count(self) -> int:
        return math.prod(self.shape)  # Python ints: a forged shape cannot overflow


def _bad_npy(path: str, why: str) -> DatasetError:
    return DatasetError(f"{path}: not a valid .npy file ({why})")


def parse_npy_header(path: str, raw: bytes) -> NpyHeader:
    """The header of a .npy file from its first bytes (at least the whole header).
    Accepts what numpy's format versions 1-3 allow for a dtype given as a string."""
    if len(raw) < 8 and _NPY_MAGIC.startswith(raw[:6]):
        raise _bad_npy(path, f"{len(raw)} bytes, shorter than any .npy header")
    if raw[:6] != _NPY_MAGIC:
        raise _bad_npy(path, "no .npy magic string at the start")
    major, minor = raw[6], raw[7]
    if major not in _NPY_LENGTH or minor != 0:
        raise _bad_npy(path, f"format version {major}.{minor}; known: 1.0, 2.0, 3.0")
    fmt, encoding = _NPY_LENGTH[major]
    start = 8 + struct.calcsize(fmt)
    if len(raw) < start:
        raise _bad_npy(path, "truncated in the header length")
    (length,) = struct.unpack(fmt, raw[8:start])
    if length > _NPY_HEADER_MAX:
        raise _bad_npy(path, f"header of {length} bytes, more than {_NPY_HEADER_MAX}")
    if len(raw) < start + length:
        raise _bad_npy(path, f"truncated in the header ({len(raw) - start} of {length} bytes)")
    try:
        text = raw[start:start + length].decode(encoding)
    except UnicodeDecodeError as e:
        raise _bad_npy(path, f"header is not {encoding}: {e}") from None
    body = text.rstrip(" \n\r\t\x00")
    if not (body.lstrip().startswith("{") and body.endswith("}")):
        raise _bad_npy(path, f"header is not a dict literal: {text.strip()[:80]!r}")
    body = body.lstrip()[1:-1]
    found: dict[str, object] = {}
    pos, comma = 0, True
    while body[pos:].strip():
        m = _NPY_ENTRY.match(body, pos)
        if m is None or not comma:
            raise _bad_npy(path, f"cannot parse the header at {body[pos:].strip()[:40]!r}")
        key = m["key"]
        if key in found:
            raise _bad_npy(path, f"header has {key!r} twice")
        found[key] = m
        pos, comma = m.end(), bool(m["comma"])
    if set(found) != {"descr", "fortran_order", "shape"}:
        raise _bad_npy(path, f"header keys {sorted(found)}, expected ['descr', 'fortran_order', 'shape']")
    d, fo, sh = found["descr"], found["fortran_order"], found["shape"]
    if d["descr"] is None:
        raise _bad_npy(path, "'descr' is not a dtype string (structured dtypes are not stored)")
    if fo["bool"] is None:
        raise _bad_npy(path, "'fortran_order' is not True or False")
    if sh["shape"] is None:
        raise _bad_npy(path, "'shape' is not a tuple")
    items = sh["shape"].split(",")
    if items[-1].strip() == "":
        items = items[:-1]  # "(5,)" and "()"
    elif len(items) == 1:
        raise _bad_npy(path, f"'shape' ({sh['shape']}) is not a tuple (one dimension needs a trailing comma)")
    dims = [_NPY_INT.fullmatch(x) for x in items]
    if not all(dims):
        raise _bad_npy(path, f"'shape' ({sh['shape']}) is not a tuple of non-negative integers")
    try:
        dtype = np.dtype(d["descr"])
    except TypeError as e:
        raise _bad_npy(path, f"'descr' {d['descr']!r} is not a dtype ({e})") from None
    return NpyHeader(tuple(int(x[1]) for x in dims), fo["bool"] == "True", dtype, start + length)


def _shaped(a: np.ndarray, h: NpyHeader, path: str) -> np.ndarray:
    if a.size != h.count:
        raise DatasetError(f"{path}: truncated ({a.size} of {h.count} values)")
    return a.reshape(h.shape, order="F" if h.fortran_order else "C")


def _read_header(fs, path: str) -> NpyHeader:
    """The header of a .npy file, without reading its data."""
    try:
        with fs.open(path, "rb") as f:
            raw = f.read(12)
            fmt = _NPY_LENGTH.get(raw[6]) if len(raw) == 12 and raw[:6] == _NPY_MAGIC else None
            if fmt is not None:  # else parse_npy_header says what is wrong with the start
                start = 8 + struct.calcsize(fmt[0])
                length = struct.unpack(fmt[0], raw[8:start])[0]
                raw += f.read(max(0, start + min(length, _NPY_HEADER_MAX) - len(raw)))
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing file") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read ({e})") from None
    return parse_npy_header(path, raw)


def _load_checked(fs, path: str, spec: _Spec, mmap: bool) -> np.ndarray:
    h = _read_header(fs, path)
    shape, dtype, data_offset = h.shape, h.dtype, h.data_offset
    if dtype != spec.dtype:
        raise DatasetError(f"{path}: dtype {dtype}, expected {spec.dtype}")
    if dtype.hasobject:
        raise DatasetError(f"{path}: dtype {dtype} holds Python objects; pickled arrays are never loaded")
    expected = tuple(shape if s is None else s for s, shape in zip(spec.shape, shape)) \
        if len(shape) == len(spec.shape) else spec.shape
    if tuple(shape) != tuple(expected):
        want = ", ".join("*" if s is None else str(s) for s in spec.shape) + ("," if len(spec.shape) == 1 else "")
        raise DatasetError(f"{path}: shape {tuple(shape)}, expected ({want})")
    need = data_offset + h.count * dtype.itemsize
    if fs.size(path) < need:
        raise DatasetError(f"{path}: truncated ({fs.size(path)} bytes, header promises {need})")
    try:
        a = fs.load_npy(path, h, mmap and spec.mmap and h.count > 0 and len(shape) > 0)
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"{path}: cannot read ({e})") from None
    if spec.finite and a.dtype.kind == "f":
        _check_finite(a, path)
    return a


def _check_finite(a: np.ndarray, path: str, chunk: int = 1 << 20) -> None:
    # chunked so that a memory-mapped cloud of millions of points is never copied whole
    if a.ndim == 0:
        if not np.isfinite(a):
            raise DatasetError(f"{path}: non-finite value")
        return
    for start in range(0, len(a), chunk):
        block = np.asarray(a[start: start + chunk])
        ok = np.isfinite(block)
        if not ok.all():
            row = start + int(np.flatnonzero(~ok.reshape(len(block), -1).all(axis=1))[0])
            raise DatasetError(f"{path}: non-finite value (first at row {row})")


# ---------------------------------------------------------------------------------------


class Store:
    """Datasets under one root folder (path or fsspec URL, default: the settings' datasets_dir).

    durable: fsync every file and folder before the rename that publishes a write, so a
    power cut leaves the old or the new version (default on; REFPATH_STORE_FSYNC=0 turns
    it off for scratch stores, where it costs most of a small write's time).
    """

    def __init__(self, root=None, durable: bool | None = None):
        if root is None:
            from .settings import get_settings

            root = get_settings().datasets_dir
        self.url = os.fspath(root)
        self.fs, self.root = _filesystem(root, durable)

    def __repr__(self) -> str:
        return f"Store({self.url!r})"

    # -- names and paths -------------------------------------------------------------

    def path(self, name: str) -> str:
        return self.fs.join(self.root, validate_name(name))

    def _file(self, name: str, rel: str) -> str:
        return self.fs.join(self.path(name), *rel.split("/"))

    def exists(self, name: str) -> bool:
        return self.fs.isfile(self._file(name, MANIFEST))

    def names(self) -> list[str]:
        """Folder names that hold a manifest (temporary and hidden folders excluded)."""
        out = []
        for n in self.fs.listdir(self.root):
            if n.startswith(".") or not _NAME_RE.match(n) or ".." in n:
                continue
            if self.fs.isfile(self.fs.join(self.root, n, MANIFEST)):
                out.append(n)
        return out

    # -- datasets ---------------------------------------------------------------------

    def write_dataset(self, ds: Dataset, overwrite: bool = False) -> str:
        """Validate `ds` and write it atomically as dataset `ds.manifest.name`; returns its path."""
        name = validate_name(ds.manifest.name)
        try:
            ds.validate()
        except DatasetError as e:
            raise DatasetError(f"dataset {name!r} not written: {e}") from None
        target = self.path(name)
        if not overwrite and self.fs.exists(target):
            raise DatasetError(f"{target}: dataset {name!r} already exists (use overwrite)")
        manifest = Manifest(**{**vars(ds.manifest), "sensors": ds.present_parts(), "format_version": FORMAT_VERSION})

        def fill(w: _FolderWriter) -> None:
            w.array("scan_timestamps.npy", np.asarray(ds.scan_timestamps, np.float64))
            if ds.scans is not None:
                s = ds.scans
                w.array("scans/offsets.npy", np.asarray(s.offsets, np.int64))
                w.array("scans/points.npy", np.asarray(s.points, np.float32))
                if s.classes is not None:
                    w.array("scans/classes.npy", np.asarray(s.classes, np.uint8))
                if s.intensity is not None:
                    w.array("scans/intensity.npy", np.asarray(s.intensity, np.float32))
            for part in _TRAJECTORY_PARTS:
                t: Trajectory | None = getattr(ds, part)
                if t is not None:
                    w.array(f"{part}/timestamps.npy", t.timestamps)
                    w.array(f"{part}/poses.npy", t.poses)
                    if t.indices is not None:
                        w.array(f"{part}/indices.npy", t.indices)
                    w.json(f"{part}/meta.json", {"name": t.name, "meta": t.meta}, f"{part}.meta")
            if ds.imu is not None:
                w.array("imu/timestamps.npy", np.asarray(ds.imu.timestamps, np.float64))
                w.array("imu/angular_velocity.npy", np.asarray(ds.imu.angular_velocity, np.float64))
            if ds.gps is not None:
                g = ds.gps
                w.array("gps/timestamps.npy", np.asarray(g.timestamps, np.float64))
                w.array("gps/xy.npy", np.asarray(g.xy, np.float64))
                w.array("gps/latlon.npy", np.asarray(g.latlon, np.float64))
                w.array("gps/altitude.npy", np.asarray(g.altitude, np.float64))
                w.array("gps/quality.npy", np.asarray(g.quality, np.int8))
                w.array("gps/hdop.npy", np.asarray(g.hdop, np.float64))
            if ds.map is not None:
                m = ds.map
                w.array("map/segments.npy", np.asarray(m.segments, np.float64))
                w.array("map/building_ids.npy", np.asarray(m.building_ids, np.int32))
                if m.building_heights is not None:
                    w.array("map/building_heights.npy", np.asarray(m.building_heights, np.float64))
            # the manifest last: a folder with a manifest is complete
            w.json(MANIFEST, manifest.to_json(), MANIFEST)

        return _atomic_folder(self.fs, target, fill, overwrite)

    def read_manifest(self, name: str) -> Manifest:
        return self._manifest_at(self.path(name), expect_name=name)

    def set_start_pose(self, name: str, pose, source: str) -> Manifest:
        """Record the dataset's known start pose (3 or 6 values, radians) in its manifest.

        The manifest is rewritten beside itself and renamed over the old one: readers see the
        old or the new file, never half of one. Returns the new manifest."""
        m = self.read_manifest(name)
        m.extra = {**m.extra, "start_pose": [float(v) for v in pose], "start_pose_source": source}
        m.start_pose()  # refuses a malformed pose before anything is written
        text = json.dumps(m.to_json(), indent=2, default=_json_default, allow_nan=False) + "\n"
        final = self.fs.join(self.path(name), MANIFEST)
        tmp = self.fs.join(self.path(name), f"{_TMP_PREFIX}{MANIFEST}-{uuid.uuid4().hex[:12]}")
        with self.fs.open(tmp, "wb") as f:
            f.write(text.encode())
            self.fs.sync_file(f)
        self.fs.replace_file(tmp, final)
        self.fs.sync_dir(self.path(name))
        return m

    def _manifest_at(self, folder: str, expect_name: str | None = None) -> Manifest:
        p = self.fs.join(folder, MANIFEST)
        try:
            with self.fs.open(p, "rb") as f:
                d = json.loads(f.read().decode("utf-8"))
        except FileNotFoundError:
            if not self.fs.isdir(folder):
                raise DatasetError(f"{folder}: no such dataset in store {self.url}") from None
            raise DatasetError(f"{p}: missing file (not a dataset folder)") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{p}: bad JSON: {e}") from None
        if not isinstance(d, dict):
            raise DatasetError(f"{p}: expected a JSON object, got {type(d).__name__}")
        m = Manifest.from_json(d, source=p)
        if m.format_version > FORMAT_VERSION:
            raise DatasetError(f"{p}: format_version {m.format_version} is newer than this refpath "
                               f"supports ({FORMAT_VERSION})")
        if m.n_scans < 0:
            raise DatasetError(f"{p}: n_scans {m.n_scans} is negative")
        if len(m.offset) != 2 or not all(np.isfinite(m.offset)):
            raise DatasetError(f"{p}: offset must be two finite numbers (easting, northing), got {list(m.offset)}")
        unknown = set(m.sensors) - set(Dataset.PARTS)
        if unknown:
            raise DatasetError(f"{p}: unknown sensors {sorted(unknown)}; known: {list(Dataset.PARTS)}")
        if expect_name is not None:
            m.name = expect_name  # the folder name is the dataset's name (a copied folder keeps working)
        return m

    def read_dataset(self, name: str, parts=None, mmap: bool = True) -> Dataset:
        """Load dataset `name`. `parts`: names from Dataset.PARTS to load (default all);
        parts not asked for or absent are None. Points, classes and intensity are
        memory-mapped (read-only) when `mmap` and the store is local."""
        folder = self.path(name)
        m = self.read_manifest(name)
        wanted = _parse_parts(parts)
        have = set(m.sensors)
        n = m.n_scans
        f = lambda rel: self.fs.join(folder, *rel.split("/"))
        load = lambda rel, dtype, shape, **kw: _load_checked(
            self.fs, f(rel), _Spec(rel, np.dtype(dtype), shape, **kw), mmap)
        opt = lambda rel: self.fs.isfile(f(rel))

        ds = Dataset(manifest=m, scan_timestamps=load("scan_timestamps.npy", np.float64, (n,)))
        if n > 1 and np.any(np.diff(ds.scan_timestamps) < 0):
            raise DatasetError(f"{f('scan_timestamps.npy')}: not sorted in time")

        if "scans" in wanted and "scans" in have:
            offsets = load("scans/offsets.npy", np.int64, (n + 1,))
            if len(offsets) and (offsets[0] != 0 or np.any(np.diff(offsets) < 0)):
                raise DatasetError(f"{f('scans/offsets.npy')}: must start at 0 and never decrease")
            total = int(offsets[-1]) if len(offsets) else 0
            pts = load("scans/points.npy", np.float32, (total, 3), mmap=True)
            classes = load("scans/classes.npy", np.uint8, (total,), mmap=True) if opt("scans/classes.npy") else None
            inten = load("scans/intensity.npy", np.float32, (total,), mmap=True) \
                if opt("scans/intensity.npy") else None
            ds.scans = Scans(pts, offsets, classes, inten)
        for part in _TRAJECTORY_PARTS:
            if part in wanted and part in have:
                ts = load(f"{part}/timestamps.npy", np.float64, (n,) if part in ("truth", "scan_odometry") else (None,))
                k = len(ts)
                poses = load(f"{part}/poses.npy", np.float64, (k, 6))
                idx = load(f"{part}/indices.npy", np.int64, (k,)) if opt(f"{part}/indices.npy") else None
                meta = self._json(f(f"{part}/meta.json")) if opt(f"{part}/meta.json") else {}
                ds_t = Trajectory(ts, poses, idx, name=str(meta.get("name", part)), meta=dict(meta.get("meta", {})))
                setattr(ds, part, ds_t)
        if "imu" in wanted and "imu" in have:
            ts = load("imu/timestamps.npy", np.float64, (None,))
            ds.imu = Imu(ts, load("imu/angular_velocity.npy", np.float64, (len(ts), 3)))
        if "gps" in wanted and "gps" in have:
            ts = load("gps/timestamps.npy", np.float64, (None,))
            k = len(ts)
            ds.gps = GpsFixes(  # NaN marks "no fix" in the position columns
                ts, load("gps/xy.npy", np.float64, (k, 2), finite=False),
                load("gps/latlon.npy", np.float64, (k, 2), finite=False),
                load("gps/altitude.npy", np.float64, (k,), finite=False),
                load("gps/quality.npy", np.int8, (k,)),
                load("gps/hdop.npy", np.float64, (k,), finite=False))
        if "map" in wanted and "map" in have:
            seg = load("map/segments.npy", np.float64, (None, 4))
            ids = load("map/building_ids.npy", np.int32, (len(seg),))
            heights = load("map/building_heights.npy", np.float64, (None,), finite=False) \
                if opt("map/building_heights.npy") else None
            ds.map = ReferenceMap(seg, ids, heights)
        try:
            ds.validate()  # cross-part consistency, the same rules as on write
        except DatasetError as e:
            raise DatasetError(f"{folder}: {e}") from None
        return ds

    def _json(self, path: str):
        try:
            with self.fs.open(path, "rb") as fh:
                return json.loads(fh.read().decode("utf-8"))
        except FileNotFoundError:
            raise DatasetError(f"{path}: missing file") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{path}: bad JSON: {e}") from None

    def list_entries(self) -> list[tuple[str, Manifest | DatasetError]]:
        """Every dataset folder with its manifest, or the error that stops reading it."""
        out = []
        for n in self.names():
            try:
                out.append((n, self.read_manifest(n)))
            except DatasetError as e:
                out.append((n, e))
        return out

    def list_datasets(self) -> list[Manifest]:
        """Manifests of the readable datasets, sorted by name (broken ones: see list_entries)."""
        return [m for _, m in self.list_entries() if isinstance(m, Manifest)]

    def describe(self, name: str) -> dict:
        """The manifest plus the path and, per array file, its shape and dtype (headers only)."""
        m = self.read_manifest(name)
        folder = self.path(name)
        arrays = {}
        size = 0
        for rel in self._array_files(folder):
            p = self.fs.join(folder, *rel.split("/"))
            h = _read_header(self.fs, p)
            arrays[rel[:-4]] = {"shape": list(h.shape), "dtype": str(h.dtype)}
            size += self.fs.size(p)
        n_points = arrays.get("scans/points", {}).get("shape", [0])[0]
        n_segments = arrays.get("map/segments", {}).get("shape", [0])[0]
        return {**m.to_json(), "path": folder, "n_points": int(n_points), "n_segments": int(n_segments),
                "arrays": arrays, "bytes": int(size),
                "artifacts": [{"kind": a["kind"], "run_id": a["run_id"]} for a in self.list_artifacts(name)]}

    def _array_files(self, folder: str) -> list[str]:
        out = []
        for e in self.fs.listdir(folder):
            if e.endswith(".npy"):
                out.append(e)
            elif e not in (ARTIFACTS,) and self.fs.isdir(self.fs.join(folder, e)):
                out += [f"{e}/{x}" for x in self.fs.listdir(self.fs.join(folder, e)) if x.endswith(".npy")]
        return out

    def delete(self, name: str) -> None:
        """Remove dataset `name` (and its artifacts): renamed away first, so it vanishes at once."""
        target = self.path(name)
        if not self.fs.exists(target):
            raise DatasetError(f"{target}: no such dataset in store {self.url}")
        old = self.fs.join(self.root, f"{_OLD_PREFIX}{name}-{uuid.uuid4().hex[:12]}")
        self.fs.rename(target, old)
        self.fs.rmtree(old)

    def cleanup(self, dead_writers_only: bool = False) -> list[str]:
        """Remove leftovers of interrupted writes (hidden .tmp-/.old- folders of datasets and
        artifacts); returns their paths relative to the root. Only when no write is running,
        or with `dead_writers_only`: then only those of processes of this host that died."""
        gone = []

        def sweep(folder: str, rel: str) -> None:
            for n in self.fs.listdir(folder):
                if n.startswith((_TMP_PREFIX, _OLD_PREFIX)) and (not dead_writers_only or _writer_dead(n)):
                    self.fs.rmtree(self.fs.join(folder, n))
                    gone.append(f"{rel}{n}")

        sweep(self.root, "")
        for name in self.names():
            base = self.fs.join(self.path(name), ARTIFACTS)
            for kind in self.fs.listdir(base):
                sweep(self.fs.join(base, kind), f"{name}/{ARTIFACTS}/{kind}/")
        return gone

    # -- artifacts --------------------------------------------------------------------

    def artifact_path(self, dataset: str, kind: str, run_id: str) -> str:
        return self.fs.join(self.path(dataset), ARTIFACTS, validate_name(kind, "artifact kind"),
                            validate_name(str(run_id), "run id"))

    def write_artifact(self, dataset: str, kind: str, run_id: str, arrays: dict[str, np.ndarray],
                       meta: dict | None = None, overwrite: bool = False) -> str:
        """Write the arrays (each `<key>.npy`) and meta.json of one run, atomically; returns the folder."""
        if not self.exists(dataset):
            raise DatasetError(f"{self.path(dataset)}: no such dataset in store {self.url}")
        target = self.artifact_path(dataset, kind, run_id)
        if not overwrite and self.fs.exists(target):
            raise DatasetError(f"{target}: artifact already exists (use overwrite)")
        checked = {}
        for key, a in arrays.items():
            validate_name(key, "artifact array name")
            a = np.asarray(a)
            if a.dtype.kind not in "biufc":
                raise DatasetError(f"{target}: array {key!r} has dtype {a.dtype}; only numeric arrays are stored")
            checked[key] = a

        def fill(w: _FolderWriter) -> None:
            for key, a in checked.items():
                w.array(f"{key}.npy", a)
            w.json("meta.json", {"kind": kind, "run_id": str(run_id), "dataset": dataset, "meta": meta or {}},
                   f"{target}/meta.json")

        return _atomic_folder(self.fs, target, fill, overwrite)

    def read_artifact(self, dataset: str, kind: str, run_id: str, mmap: bool = True,
                      keys=None) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays by name, meta) of one run; `keys` limits which arrays are loaded."""
        folder = self.artifact_path(dataset, kind, run_id)
        meta_path = self.fs.join(folder, "meta.json")
        if not self.fs.isfile(meta_path):
            raise DatasetError(f"{folder}: no such artifact (dataset {dataset!r}, kind {kind!r}, run {run_id!r})")
        doc = self._json(meta_path)
        if not isinstance(doc, dict) or not isinstance(doc.get("meta", {}), dict):
            raise DatasetError(f"{meta_path}: expected a JSON object with a 'meta' object")
        names = [e[:-4] for e in self.fs.listdir(folder) if e.endswith(".npy")]
        if keys is not None:
            missing = set(keys) - set(names)
            if missing:
                raise DatasetError(f"{folder}: no array(s) {sorted(missing)}; has {names}")
            names = [k for k in names if k in set(keys)]
        arrays = {}
        for k in names:
            p = self.fs.join(folder, f"{k}.npy")
            h = _read_header(self.fs, p)
            arrays[k] = _load_checked(self.fs, p, _Spec(f"{k}.npy", h.dtype, h.shape, finite=False, mmap=True),
                                      mmap)
        return arrays, doc.get("meta", {})

    def list_artifacts(self, dataset: str, kind: str | None = None) -> list[dict]:
        """[{kind, run_id, path, arrays, meta}] of a dataset's runs, sorted by kind then run id."""
        base = self.fs.join(self.path(dataset), ARTIFACTS)
        kinds = [validate_name(kind, "artifact kind")] if kind is not None else self.fs.listdir(base)
        out = []
        for k in kinds:
            if k.startswith("."):
                continue
            for r in self.fs.listdir(self.fs.join(base, k)):
                folder = self.fs.join(base, k, r)
                meta_path = self.fs.join(folder, "meta.json")
                if r.startswith(".") or not self.fs.isfile(meta_path):
                    continue  # temporary folder of a write in progress
                try:
                    meta = self._json(meta_path).get("meta", {})
                except (DatasetError, AttributeError):
                    meta = None
                out.append({"kind": k, "run_id": r, "path": folder, "meta": meta,
                            "arrays": [e[:-4] for e in self.fs.listdir(folder) if e.endswith(".npy")]})
        return out

    def delete_artifact(self, dataset: str, kind: str, run_id: str) -> None:
        folder = self.artifact_path(dataset, kind, run_id)
        if not self.fs.exists(folder):
            raise DatasetError(f"{folder}: no such artifact")
        old = self.fs.join(self.fs.parent(folder), f"{_OLD_PREFIX}{run_id}-{uuid.uuid4().hex[:12]}")
        self.fs.rename(folder, old)
        self.fs.rmtree(old)


def _parse_parts(parts) -> set[str]:
    if parts is None:
        return set(Dataset.PARTS)
    if isinstance(parts, str):
        parts = [parts]
    parts = set(parts)
    unknown = parts - set(Dataset.PARTS)
    if unknown:
        raise DatasetError(f"unknown dataset part(s) {sorted(unknown)}; known: {list(Dataset.PARTS)}")
    return parts


def open_store() -> Store:
    """The store of the settings (REFPATH_DATA_DIR/datasets)."""
    return Store()


def is_dataset_dir(path) -> bool:
    """True if `path` (folder or fsspec URL) holds a dataset manifest."""
    try:
        fs, p = _filesystem(path)
        return fs.isfile(fs.join(p, MANIFEST))
    except (OSError, ValueError, ImportError):
        return False


def resolve_dataset(arg, store: Store | None = None) -> tuple[Store, str]:
    """A CLI dataset argument -> (store, name): a path/URL of a dataset folder, or a store name."""
    s = os.fspath(arg)
    looks_like_path = "/" in s or os.sep in s or "://" in s or s in (".", "..")
    if looks_like_path or (os.path.isdir(s) and is_dataset_dir(s)):
        if not is_dataset_dir(s):
            raise DatasetError(f"{s}: not a dataset folder (no {MANIFEST})")
        fs, p = _filesystem(s)
        parent, name = fs.parent(p), fs.basename(p)
        if "://" in s and not fs.local:
            parent = s.rstrip("/").rsplit("/", 1)[0]
        validate_name(name, f"dataset folder name (of {s})")
        return Store(parent), name
    store = store or open_store()
    validate_name(s)
    if not store.exists(s):
        known = store.names()
        hint = f"; known: {', '.join(known[:20])}" if known else " (the store is empty)"
        raise DatasetError(f"no dataset {s!r} in store {store.url}{hint}")
    return store, s


@contextmanager
def atomic_output_dir(path, overwrite: bool = False):
    """Yield a temporary sibling folder; on success it replaces `path` in one rename, on any
    error it is removed, so an export folder appears complete or not at all."""
    fs, target = _LocalFS(_durable_default()), os.path.abspath(os.fspath(path))
    if fs.exists(target) and not overwrite:
        raise DatasetError(f"{target}: already exists (use overwrite)")
    w = _FolderWriter(fs, target)
    try:
        yield w.tmp
        if fs.exists(target) and not fs.isdir(target):
            raise DatasetError(f"{target}: exists and is not a folder")
        w.commit(overwrite=True)
    finally:
        w.abort()
